"""`strainwatch analyze`: offline DIC of a reference image and deformed images -> CSV.

One row per point per deformed image: ``frame,x,y,u,v,exx,eyy,exy,zncc,status`` (frame: the
image's position on the command line, the reference being 0; x, y in the reference image, px;
u, v in px of the whole image, also with ``--crop`` and ``--bin``; Green-Lagrange strains; status as
text). ``--json`` prints a summary.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np


def _read_image(path: str, args=None) -> np.ndarray:
    """A greyscale image (8 or 16 bit kept), its header checked before decoding; cut to
    ``--crop`` and binned by ``--bin`` when ``args`` gives them."""
    from dic_core.frame_shaping import shape_frame
    from drivers.image_files import read_image

    image = read_image(path)
    if args is None or (args.crop is None and args.bin == 1):
        return image
    try:
        return shape_frame(image, region=args.crop, factor=args.bin)
    except ValueError as err:
        raise ValueError(f"{path}: {err}; check --crop and --bin") from None


def _read_roi(path: str | None):
    from daemon.yaml_files import read_yaml
    from dic_core.roi import roi_from_dict

    if path is None:
        return None
    spec = read_yaml(path, what="ROI file") or {}
    if not isinstance(spec, dict):
        raise ValueError(f"ROI file {path}: expected include: / exclude: lists at the top level")
    try:
        return roi_from_dict(spec)
    except (KeyError, TypeError, IndexError) as err:  # a shape without its keys
        raise ValueError(f"ROI file {path}: a shape is malformed ({type(err).__name__}: {err}); "
                         "see `strainwatch analyze --help`") from None


def check_options(args) -> None:
    """Refuse impossible options and images before any DIC runs (a clear error, no traceback)."""
    from drivers.image_files import check_image_series
    from drivers.safe_files import output_file_problem

    if args.subset < 5 or args.subset % 2 == 0:
        raise ValueError(f"--subset {args.subset}: give an odd size of 5 px or more (e.g. 21)")
    if args.step < 1:
        raise ValueError(f"--step {args.step}: give a grid step of 1 px or more")
    if args.strain_window < 3 or args.strain_window % 2 == 0:
        raise ValueError(f"--strain-window {args.strain_window}: give an odd number of 3 or more")
    if not 0.3 <= args.min_zncc < 1.0:
        raise ValueError(f"--min-zncc {args.min_zncc}: give a correlation from 0.3 to below 1")
    if args.bin < 1 or args.bin > 16:
        raise ValueError(f"--bin {args.bin}: give a binning factor from 1 (off) to 16")
    if args.roi is not None and (args.crop is not None or args.bin > 1):
        raise ValueError("--roi shapes are in the pixels of the whole image: give them without "
                         "--crop and --bin, or give the region as --crop alone")
    if args.search < 1:
        raise ValueError(f"--search {args.search}: give a search radius of 1 px or more")
    if not (args.prefilter >= 0 and np.isfinite(args.prefilter)):
        raise ValueError(f"--prefilter {args.prefilter}: give a sigma of 0 (off) or more")
    if Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} is a folder; give a CSV file name")
    if Path(args.out).parent.exists() and (bad := output_file_problem(args.out)):
        raise ValueError(bad)
    check_image_series([args.reference, *args.deformed],
                       min_side=args.subset if args.crop is None and args.bin == 1 else 1,
                       why_min=f"one {args.subset} px subset; use a smaller --subset")


def run_analysis(args) -> dict:
    """Run the analysis described by the parsed ``args``; write the CSV; return the summary."""
    from dic_core.frame_shaping import to_full_frame
    from dic_core.roi import MIN_SUBSET_CONTRAST, grid_points, roi_mask
    from dic_core.sequence import SequenceTracker
    from dic_core.strain import strain_at_points
    from dic_core.tracking import PointStatus

    check_options(args)
    from daemon.kernel_cache import preparing_text

    # the first run compiles the kernels: said (on stderr), so that it does not seem to hang
    print(f"strainwatch analyze: {preparing_text()}", file=sys.stderr, flush=True)
    t_kernels = time.perf_counter()
    ref = _read_image(args.reference, args)
    if min(ref.shape) < args.subset:
        raise ValueError(f"the image, cut and binned, is {ref.shape[1]} x {ref.shape[0]} px: "
                         f"smaller than one {args.subset} px subset; use a smaller --subset, "
                         "--bin or a larger --crop")
    roi = _read_roi(args.roi)
    # the live daemon's grid for the same ROI, step and subset: patternless subsets left out
    pts = grid_points(ref.shape, subset_size=args.subset, step=args.step, roi=roi, image=ref)
    if len(pts) == 0:
        raise ValueError("no points of interest: the ROI is empty, smaller than one subset, or "
                         "holds no pattern (no subset's grey levels vary by "
                         f"{MIN_SUBSET_CONTRAST:g} or more); check --roi and the images")
    mask = roi_mask(roi, ref.shape) if roi is not None and roi.exclude else None
    seq = SequenceTracker(ref, pts, reference_mode=args.reference_mode, subset_size=args.subset,
                          shape_function=args.shape, mask=mask, search_radius=args.search,
                          spline_order=5 if args.interp == "quintic" else 3,
                          prefilter_sigma=args.prefilter, min_zncc=args.min_zncc)
    xy = to_full_frame(pts, region=args.crop, factor=args.bin)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n_conv = 0
    n_total = 0
    t_dic = 0.0
    with open(out, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "x", "y", "u", "v", "exx", "eyy", "exy", "zncc", "status"])
        for frame, path in enumerate(args.deformed, start=1):
            img = _read_image(path, args)
            t0 = time.perf_counter()
            r = seq.track(img)
            t_dic += time.perf_counter() - t0
            ok = r.status == PointStatus.CONVERGED
            u = np.where(ok, r.u, np.nan)
            v = np.where(ok, r.v, np.nan)
            s = strain_at_points(pts, u, v, subset_size=args.subset,
                                 strain_window=args.strain_window, step=float(args.step))
            names = [PointStatus(int(c)).name.lower() for c in r.status]
            # points and displacements in pixels of the whole image, whatever --crop and --bin
            u, v = u * args.bin, v * args.bin
            for k in range(len(pts)):
                w.writerow([frame, f"{xy[k, 0]:.3f}", f"{xy[k, 1]:.3f}", f"{u[k]:.6f}",
                            f"{v[k]:.6f}", f"{s.exx[k]:.7g}", f"{s.eyy[k]:.7g}",
                            f"{s.exy[k]:.7g}", f"{r.zncc[k]:.6f}", names[k]])
            n_conv += int(ok.sum())
            n_total += len(pts)
            if frame == 1:
                print(f"strainwatch analyze: DIC kernels ready, first frame done in "
                      f"{time.perf_counter() - t_kernels:.1f} s", file=sys.stderr, flush=True)
            # progress on stderr, with --json too (its summary alone goes to stdout)
            print(f"frame {frame}/{len(args.deformed)}: {ok.mean() * 100:.1f} % converged",
                  file=sys.stderr, flush=True)
    return {"points": int(len(pts)), "frames": len(args.deformed),
            "converged_fraction": n_conv / max(1, n_total),
            "time_per_point_s": t_dic / max(1, n_total),
            "vsg_size_px": (args.strain_window - 1) * args.step + args.subset,
            "reference_updates": list(seq.updates), "interpolation": args.interp,
            "prefilter_px": args.prefilter, "out": str(out),
            "crop": None if args.crop is None else dataclasses.astuple(args.crop), "bin": args.bin}


def _analyze(args) -> int:
    try:
        summary = run_analysis(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"strainwatch analyze: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
    return 0


def _region(text: str):
    from dic_core.frame_shaping import parse_region

    try:
        return parse_region(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def register(sub) -> None:
    p = sub.add_parser("analyze",
                       help="offline DIC: reference + deformed images -> CSV of u, v, strain")
    p.add_argument("reference", help="reference image (TIFF, PNG or JPEG, 8 or 16 bit)")
    p.add_argument("deformed", nargs="+", help="deformed images, in order")
    p.add_argument("--roi", help="ROI YAML: include/exclude lists of rectangle/polygon/circle")
    p.add_argument("--crop", type=_region, metavar="X,Y,W,H",
                   help="cut every image to this rectangle (pixels of the whole image) before "
                        "anything else: for big DSLR frames")
    p.add_argument("--bin", type=int, default=1, metavar="N",
                   help="average N x N pixel blocks after the crop (default 1: off); --subset and "
                        "--step are then in binned pixels, the CSV's x, y, u, v in the whole "
                        "image's")
    p.add_argument("--subset", type=int, default=21, help="subset size, px (default 21)")
    p.add_argument("--step", type=int, default=10, help="grid step, px (default 10)")
    p.add_argument("--shape", choices=["auto", "affine", "quadratic"], default="auto",
                   help="subset shape function (default auto: affine, and quadratic for the "
                        "subsets that are not affine)")
    p.add_argument("--strain-window", type=int, default=9, dest="strain_window",
                   help="strain window, grid points per side (odd, default 9)")
    p.add_argument("--reference", choices=["fixed", "incremental"], default="fixed",
                   dest="reference_mode", help="fixed or incremental reference (default fixed)")
    p.add_argument("--min-zncc", type=float, default=0.9, dest="min_zncc",
                   help="accept a subset when its correlation with the reference reaches this "
                        "(default 0.9, for speckle; 0.8 for natural or low-contrast textures)")
    p.add_argument("--search", type=int, default=30, help="re-seed search radius, px (default 30)")
    # Defaults from bench/accuracy.py: the quintic spline with a 0.5 px Gaussian pre-filter keeps
    # the interpolation bias under 0.0005 px on synthetic and DIC Challenge images.
    p.add_argument("--interp", choices=["cubic", "quintic"], default="quintic",
                   help="B-spline interpolation (default quintic; cubic is ~1.5x faster)")
    p.add_argument("--prefilter", type=float, default=0.5,
                   help="Gaussian pre-filter sigma applied to all images, px (default 0.5; 0: off)")
    p.add_argument("--out", required=True, help="output CSV")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")

    p.set_defaults(func=_analyze)
