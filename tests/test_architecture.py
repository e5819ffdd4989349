"""The arrows point one way: daemon -> drivers -> dic_core (import-linter contract in pyproject)."""
import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_layers_are_respected():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("import-linter is not installed (pip install -e '.[test]')")
    r = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 kept, 0 broken" in r.stdout


def test_dic_core_does_no_io():
    """dic_core is pure: it neither reads nor writes files, prints, starts threads or talks to ports."""
    banned_calls = {"open", "print", "input"}
    banned_attrs = {"imread", "imwrite", "VideoCapture", "VideoWriter", "read_text", "write_text"}
    banned_modules = {"threading", "socket", "subprocess", "serial", "multiprocessing", "logging"}
    offenders = []
    for path in sorted((ROOT / "dic_core").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, ast.Call):
                f = node.func
                if isinstance(f, ast.Name) and f.id in banned_calls:
                    offenders.append(f"{where}: calls {f.id}()")
                if isinstance(f, ast.Attribute) and f.attr in banned_attrs:
                    offenders.append(f"{where}: calls .{f.attr}()")
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                for n in names:
                    if n.split(".")[0] in banned_modules:
                        offenders.append(f"{where}: imports {n}")
    assert not offenders, "\n".join(offenders)
