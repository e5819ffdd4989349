"""Calibration, plane mapping and the thesis's two experiments, with a known camera.

    /work/venv/bin/python bench/calibration.py [--repeats 3]

Every figure is printed beside its target. Images are rendered through the camera model
(supersampled 3x3, analytic anti-aliasing, noise sigma 1 grey level for boards, 2 for dots).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from dic_core.calibration import BoardSpec, calibrate_camera, detect_board
from dic_core.dot_targets import centre_on_plane, segment_dots
from dic_core.plane_mapping import CoverageStatus, check_coverage, coverage_fraction, plane_from_board
from dic_core.synthetic_targets import (CameraModel, CharucoPattern, Checkerboard, DotPlate,
                                        calibration_poses, plane_pose, pose_on_plane, project,
                                        render_plane)

CAMERA = CameraModel(1024, 768, fx=1300.0, fy=1302.0, cx=515.3, cy=380.6,
                     k1=-0.15, k2=0.10, p1=0.0006, p2=-0.0004)
BOARD = Checkerboard(cols=9, rows=6, square_mm=20.0)
SPEC = BoardSpec.parse("checkerboard:9x6:20")
SS = 3


def calibration_run(seed, *, n=20, spread=(120.0, 90.0), extras=False):
    rng = np.random.default_rng(seed)
    poses = calibration_poses(n, board_centre_mm=(80, 50), distance_mm=650, spread_mm=spread,
                              seed=seed)
    imgs = [render_plane(CAMERA, p, BOARD, supersample=SS, noise_sigma=1.0, rng=rng) for p in poses]
    if extras:
        imgs.append(render_plane(CAMERA, poses[1], BOARD, supersample=SS, noise_sigma=1.0, rng=rng,
                                 blur_sigma=2.5))
        imgs.append(render_plane(CAMERA, poses[2], DotPlate(centres_mm=[(40, 40)], radius_mm=5),
                                 supersample=SS, noise_sigma=1.0, rng=rng))
        imgs.append(render_plane(CAMERA, poses[3], BOARD, supersample=SS, noise_sigma=1.0, rng=rng,
                                 bulge_mm=3.0, bulge_centre_mm=(80, 50), bulge_half_extent_mm=(110, 80)))
    t0 = time.perf_counter()
    dets = [detect_board(im, SPEC, name=f"view{k:02d}") for k, im in enumerate(imgs)]
    t_det = (time.perf_counter() - t0) / len(imgs)
    t0 = time.perf_counter()
    cal = calibrate_camera(dets, SPEC)
    t_cal = time.perf_counter() - t0
    return cal, t_det, t_cal


def rel_errors(cal):
    K = cal.camera_matrix
    est = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    truth = np.array([CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy])
    return 100 * np.abs(est - truth) / truth, cal.distortion[:4] - CAMERA.distortion[:4]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"camera {CAMERA.width}x{CAMERA.height}, fx {CAMERA.fx} fy {CAMERA.fy} cx {CAMERA.cx} "
          f"cy {CAMERA.cy}, k1 {CAMERA.k1} k2 {CAMERA.k2} p1 {CAMERA.p1} p2 {CAMERA.p2}")
    rels, dists, rms, tdet, tcal = [], [], [], [], []
    for r in range(args.repeats):
        cal, t_det, t_cal = calibration_run(100 + r, extras=(r == 0))
        rel, dd = rel_errors(cal)
        rels.append(rel), dists.append(dd), rms.append(cal.rms_px), tdet.append(t_det), tcal.append(t_cal)
        if r == 0:
            first = cal
    rel = np.median(rels, axis=0)
    dd = np.median(np.abs(dists), axis=0)
    print(f"\n1. checkerboard 9x6, 20 views (+3 bad in the first run), median of {args.repeats} runs")
    for name, v in zip(["fx", "fy", "cx", "cy"], rel):
        print(f"   {name} error {v:.3f} %   (target <= 0.5 %)")
    print(f"   |k1 err| {dd[0]:.4f}  |k2 err| {dd[1]:.4f}  |p1 err| {dd[2]:.5f}  |p2 err| {dd[3]:.5f}"
          "   (no target; k2 trades off against k1)")
    print(f"   RMS reprojection error {np.median(rms):.4f} px   (target: ~0.05 px at noise 1; < 0.1 px)")
    print(f"   detection {1e3 * np.median(tdet):.0f} ms/image, calibration {np.median(tcal):.2f} s  (no target)")
    print("   per-image mean reprojection error (first run):")
    for rep in first.images:
        err = "" if np.isnan(rep.mean_error_px) else f"{rep.mean_error_px:.4f} px"
        extra = "" if rep.verdict.value == "used" else f"  <- {rep.reason}"
        print(f"     {rep.name}: {rep.verdict.value:34s} {err}{extra}")
    print(f"   coverage {100 * coverage_fraction(first.coverage_hull_px, first.image_size):.0f} % of the frame")

    # ChArUco, with partly visible boards
    ch = CharucoPattern(squares_x=11, squares_y=8, square_mm=15, marker_mm=11)
    cspec = BoardSpec.parse("charuco:11x8:15:11")
    rng = np.random.default_rng(7)
    poses = calibration_poses(16, board_centre_mm=(82, 60), distance_mm=650, spread_mm=(170, 130),
                              seed=7)
    dets = [detect_board(render_plane(CAMERA, p, ch, supersample=SS, noise_sigma=1.0, rng=rng), cspec)
            for p in poses]
    corner_err = np.concatenate([np.linalg.norm(d.image_points - project(CAMERA, p, cspec.corners_mm()[d.ids][:, :2]),
                                                axis=1) for p, d in zip(poses, dets) if d.found])
    cal = calibrate_camera(dets, cspec)
    rel, _ = rel_errors(cal)
    n_corners = [len(d.ids) for d in dets if d.found]
    print(f"\n2. ChArUco 11x8, 16 views, {min(n_corners)}..{max(n_corners)} of 70 corners visible")
    print(f"   corner error RMS {np.sqrt(np.mean(corner_err ** 2)):.3f} px (checkerboard: see RMS above)")
    print("   " + "  ".join(f"{n} {v:.3f} %" for n, v in zip(["fx", "fy", "cx", "cy"], rel))
          + "   (target <= 0.5 %)")

    thesis_experiments(first)


def thesis_experiments(cal) -> None:
    rng = np.random.default_rng(11)
    specimen = plane_pose(distance_mm=660, tilt_x_deg=4, tilt_y_deg=-3, roll_deg=1.5)
    bpose = pose_on_plane(specimen, offset_mm=(-90, -60), angle_deg=2.0)  # board 2 deg off the axes
    det = detect_board(render_plane(CAMERA, bpose, BOARD, supersample=SS, noise_sigma=1.0, rng=rng), SPEC)
    axis = project(CAMERA, specimen, np.array([[0.0, -60.0], [0.0, 60.0]]))
    m = plane_from_board(det, SPEC, cal, loading_axis_px=axis)
    fov = np.ptp(m.px_to_mm([[0, CAMERA.height / 2], [CAMERA.width - 1, CAMERA.height / 2]])[:, 0])
    print(f"\n3. specimen plane tilted 4/3 deg, board 2 deg off the loading axis; field of view {fov:.0f} mm"
          f" -> 0.05 % = {0.0005 * fov:.3f} mm")

    # (1) four dots on a plate moved and turned in its plane up to 45 degrees
    sq = np.array([[0.0, 0.0], [80.0, 0.0], [80.0, 60.0], [0.0, 60.0]])
    pairs = [(i, j) for i in range(4) for j in range(i + 1, 4)]
    errs = []
    for angle in (0.0, 15.0, 30.0, 45.0):
        for shift in ((-60.0, -40.0), (0.0, -20.0), (30.0, -70.0)):
            a = np.deg2rad(angle)
            c = sq @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]) + shift
            img = render_plane(CAMERA, specimen, DotPlate(centres_mm=c, radius_mm=4), supersample=SS,
                               noise_sigma=2.0, rng=rng)
            dots = segment_dots(img)
            px = np.array([[d.x_px, d.y_px] for d in dots])
            mm = np.array([centre_on_plane(d, m) for d in dots])
            # identify dots by nearest truth (the plate's identity is not the question here)
            order = np.argmin(np.linalg.norm(m.mm_to_px(c + [0, 60])[:, None] - px[None], axis=2), axis=1)
            mm = mm[order]
            for i, j in pairs:
                errs.append(np.linalg.norm(mm[i] - mm[j]) - np.linalg.norm(c[i] - c[j]))
    errs = np.abs(errs)
    print(f"   (1) plate, 4 dots, 12 placements turned in-plane 0..45 deg: distance error RMS {np.sqrt(np.mean(errs ** 2)):.4f} mm, "
          f"max {errs.max():.4f} mm = {100 * errs.max() / fov:.4f} % of FOV   (target <= 0.05 %; thesis 0.39 mm)")

    # (1b) the same plate on a specimen plane seen obliquely, 0..45 degrees (board on that plane)
    for tilt in (0.0, 15.0, 30.0, 45.0):
        oblique = plane_pose(distance_mm=660, tilt_y_deg=tilt, tilt_x_deg=2.0)
        bdet = detect_board(render_plane(CAMERA, pose_on_plane(oblique, offset_mm=(-80, -50)), BOARD,
                                         supersample=SS, noise_sigma=1.0, rng=rng), SPEC)
        mo = plane_from_board(bdet, SPEC, cal)
        c = sq - [40.0, 30.0]
        img = render_plane(CAMERA, oblique, DotPlate(centres_mm=c, radius_mm=5), supersample=SS,
                           noise_sigma=2.0, rng=rng)
        dots = segment_dots(img)
        truth_px = project(CAMERA, oblique, c)
        order = [int(np.argmin([np.hypot(d.x_px - t[0], d.y_px - t[1]) for d in dots])) for t in truth_px]
        raw = np.array([mo.px_to_mm([[dots[k].x_px, dots[k].y_px]])[0] for k in order])
        fixed = np.array([centre_on_plane(dots[k], mo) for k in order])
        e_raw = max(abs(np.linalg.norm(raw[i] - raw[j]) - np.linalg.norm(c[i] - c[j])) for i, j in pairs)
        e_fix = max(abs(np.linalg.norm(fixed[i] - fixed[j]) - np.linalg.norm(c[i] - c[j])) for i, j in pairs)
        px_raw = max(np.hypot(dots[k].x_px - t[0], dots[k].y_px - t[1]) for k, t in zip(order, truth_px))
        px_fix = max(np.linalg.norm(mo.mm_to_px([fixed[n]])[0] - truth_px[n]) for n in range(4))
        print(f"   (1b) plate plane viewed {tilt:2.0f} deg oblique: distance error max {e_fix:.4f} mm "
              f"(image-centre mapping {e_raw:.4f} mm); centre error max {px_fix:.3f} px "
              f"(image ellipse centre {px_raw:.3f} px)   (target <= 0.05 % FOV = {0.0005 * fov:.3f} mm)")

    # (2) five dots on a beam in three-point bending
    xs = np.array([-120.0, -60.0, 0.0, 60.0, 120.0])
    L = 300.0
    ref, errs = None, []
    for delta in np.linspace(0.0, 4.3, 11):
        a = L / 2 - np.abs(xs)
        v = delta * (3 * L ** 2 * a - 4 * a ** 3) / L ** 3
        img = render_plane(CAMERA, specimen, DotPlate(centres_mm=np.column_stack([xs, v]), radius_mm=4,
                                                      plate_mm=(-150, -15, 150, 15)),
                           supersample=SS, noise_sigma=2.0, rng=rng)
        px = np.array(sorted((d.x_px, d.y_px) for d in segment_dots(img)))
        mm = m.px_to_mm(px)
        ref = mm if ref is None else ref
        errs.extend((mm[:, 1] - ref[:, 1]) - v)
        inside = all(c.status is CoverageStatus.INSIDE for c in check_coverage(m, px))
    errs = np.abs(errs)
    print(f"   (2) beam, 5 dots, deflection 0..4.3 mm (11 steps): vertical displacement error RMS "
          f"{np.sqrt(np.mean(errs ** 2)):.4f} mm, max {errs.max():.4f} mm = {100 * errs.max() / fov:.4f} % "
          f"of FOV   (target <= 0.05 %; thesis 0.18 mm); targets inside calibrated area: {inside}")

    # (3) the thesis's worst case: targets outside the area the calibration views covered
    narrow, _, _ = calibration_run(300, n=12, spread=(15.0, 10.0))
    det_n = detect_board(render_plane(CAMERA, bpose, BOARD, supersample=SS, noise_sigma=1.0, rng=rng), SPEC)
    mn = plane_from_board(det_n, SPEC, narrow, loading_axis_px=axis)
    edge = np.array([[-210.0, -100.0], [210.0, -100.0], [-210.0, 150.0], [210.0, 150.0], [0.0, 0.0]])
    px = project(CAMERA, specimen, edge)
    for name, mp in (("wide", m), ("narrow", mn)):
        e = np.linalg.norm(mp.px_to_mm(px) - (edge + [0, 60]), axis=1)
        rep = check_coverage(mp, px)
        out = [f"{r.distance_px:.0f}" for r in rep if r.status is CoverageStatus.OUTSIDE]
        print(f"   (3) calibration views {name:6s} (coverage {100 * coverage_fraction(mp.coverage_hull_px, (CAMERA.width, CAMERA.height)):.0f} %): "
              f"position error near the frame corners {e[:4].max():.3f} mm, centre {e[4]:.3f} mm; "
              f"{len(out)} of 5 points flagged outside (by {', '.join(out) or '-'} px)")


if __name__ == "__main__":
    main()
