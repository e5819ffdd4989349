"""The Rerun layout of an MCAP log: ``rerun run.mcap run.rbl`` opens it like the live view.

Rerun's MCAP importer (0.41) turns ``/camera/image`` and ``/camera/overlay`` into images (a
foxglove.RawImage frame into an ``Image`` of its grey pixels, a CompressedImage into an
``EncodedImage``) and ``/log`` into a text log by itself, but the numbers of our own protobuf
schemas (``/plot/load``, ``/plot/strain``) only become struct components: a time series needs
a *component mapping* that says which field is the scalar. This blueprint holds those mappings,
and the layout of the live view. Rerun applies a blueprint to the recordings of its
application id, which for an MCAP opened from the command line is the file's stem: ``run.rbl``
for ``run.mcap``, ``run-0001.rbl`` for ``run-0001.mcap`` (renaming one means renaming the other).
"""
from __future__ import annotations

import contextlib
import subprocess
import sys
from pathlib import Path

from daemon.log_messages import PLOT_PACKAGE

_LOAD = f"{PLOT_PACKAGE}.Load:message"
_STRAIN = f"{PLOT_PACKAGE}.Strain:message"


def _series(name: str, colour: tuple[int, int, int], component: str, field: str):
    import rerun as rr
    from rerun.blueprint.encodings import ComponentSourceKind, VisualizerComponentMapping

    return rr.SeriesLines(names=name, colors=[colour]).visualizer(mappings=[
        VisualizerComponentMapping(target="Scalars:scalars",
                                   source_kind=ComponentSourceKind.SourceComponent,
                                   source_component=component, selector=f".{field}")])


def layout():
    """The blueprint: the specimen with its overlay and the events on the left; load, strain
    and crosshead over time on the right."""
    import rerun as rr
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="Specimen", origin="/camera",
                                  contents=["/camera/image", "/camera/overlay"],
                                  overrides={"camera/overlay": [rr.EncodedImage.from_fields(
                                      draw_order=1.0, opacity=1.0)]}),
                rrb.TextLogView(name="Events", origin="/log"),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="Load (N)", origin="/plot/load", overrides={"plot/load": [
                    _series("load (N)", (230, 120, 30), _LOAD, "load_n")]}),
                rrb.TimeSeriesView(name="Strain (%)", origin="/plot/strain", overrides={
                    "plot/strain": [
                        _series("extensometer (%)", (40, 140, 230), _STRAIN, "strain_percent"),
                        _series("transverse (%)", (40, 200, 80), _STRAIN,
                                "transverse_strain_percent"),
                        _series("dot pairs (%)", (255, 60, 200), _STRAIN,
                                "dot_pair_strain_percent[]"),  # a list: each pair
                    ]}),
                rrb.TimeSeriesView(name="Crosshead (mm)", origin="/plot/load", overrides={
                    "plot/load": [_series("crosshead (mm)", (150, 150, 150), _LOAD, "position_mm")]}),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
    )


def layout_path(mcap_path: Path) -> Path:
    return Path(mcap_path).with_suffix(".rbl")


#: Layouts being written by child processes (:func:`write_layout` with ``in_child``)
_children: list[subprocess.Popen] = []


def write_layout(mcap_path: Path, *, in_child: bool = False) -> Path | None:
    """Write ``layout()`` for ``mcap_path`` to ``<stem>.rbl`` beside it; None if that failed
    (a full disk: the log matters, its layout is a convenience that can be made again).

    ``in_child``: written by a short child process, not returned for (None when it could not
    start). The Rerun SDK (0.41) keeps the two threads and the buffers of every blueprint
    stream it makes for as long as the process lives (neither disconnect nor gc ends them): a
    run rotating into 5-minute segments gained 2 threads and ~3 MB per segment (bench/soak.py),
    so a run writes its first layout itself and the later segments' in children.
    """
    path = layout_path(mcap_path)
    if in_child:
        _children[:] = [c for c in _children if c.poll() is None]  # reap the finished ones
        with contextlib.suppress(OSError):
            _children.append(subprocess.Popen(
                [sys.executable, "-m", "daemon.log_blueprint", str(mcap_path)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                cwd=str(Path(__file__).resolve().parents[1])))
        return None
    with contextlib.suppress(OSError, RuntimeError):  # Rerun reports I/O errors as RuntimeError
        layout().save(Path(mcap_path).stem, str(path))
        return path
    return None


if __name__ == "__main__":  # a later segment's layout (write_layout(..., in_child=True))
    sys.exit(0 if write_layout(Path(sys.argv[1])) is not None else 1)
