"""Strain by pointwise least squares, strain measures, extensometers and virtual strain gauges."""
from __future__ import annotations

import numpy as np
import pytest

from dic_core.extensometer import (extensometer_points, extensometer_strain,
                                   extensometer_strains, virtual_strain_gauge)
from dic_core.roi import Rectangle, grid_points
from dic_core.strain import (strain_at_points, strain_field_grid, strain_from_gradients,
                             strain_tensor, vsg_size)


def test_pls_recovers_a_linear_field_exactly_including_edges():
    step = 5.0
    j, i = np.mgrid[0:20, 0:30].astype(float)
    x, y = i * step, j * step
    u = 0.3 + 0.02 * x - 0.01 * y
    v = -1.0 + 0.005 * x + 0.03 * y
    u[4, 7] = np.nan  # a lost point: the neighbours still get a strain
    f = strain_field_grid(u, v, step=step, subset_size=21, strain_window=7,
                          measure="engineering")
    ok = np.isfinite(f.exx)
    assert ok.sum() == u.size - 1 and not ok[4, 7]
    assert np.allclose(f.gradients[ok][:, 0, 0], 0.02)
    assert np.allclose(f.gradients[ok][:, 0, 1], -0.01)
    assert np.allclose(f.exx[ok], 0.02) and np.allclose(f.eyy[ok], 0.03)
    assert np.allclose(f.exy[ok], 0.5 * (-0.01 + 0.005))
    assert f.vsg_size == vsg_size(strain_window=7, step=step, subset_size=21) == 51.0


def test_pls_smooths_a_quadratic_field_to_its_local_slope():
    step = 4.0
    pts = grid_points((200, 200), subset_size=21, step=4)
    u = 1e-4 * pts[:, 0] ** 2
    f = strain_at_points(pts, u, np.zeros(len(u)), subset_size=21, strain_window=9,
                         measure="engineering")
    interior = (pts[:, 0] > 40) & (pts[:, 0] < 160)
    # A symmetric window gives the exact derivative of a quadratic at its centre.
    assert np.allclose(f.exx[interior], 2e-4 * pts[interior, 0], atol=1e-10)


def test_strain_measures_for_a_uniaxial_stretch():
    g = np.array([[0.2, 0.0], [0.0, -0.06]])
    gl = strain_tensor(g, "green-lagrange")
    ea = strain_tensor(g, "euler-almansi")
    en = strain_tensor(g, "engineering")
    assert gl[0, 0] == pytest.approx(0.5 * (1.2 ** 2 - 1))
    assert ea[0, 0] == pytest.approx(0.5 * (1 - 1 / 1.2 ** 2))
    assert en[0, 0] == pytest.approx(0.2) and en[1, 1] == pytest.approx(-0.06)
    with pytest.raises(ValueError):
        strain_tensor(g, "logarithmic")


def test_principal_strains_and_von_mises_of_pure_shear():
    g = np.array([[0.0, 0.01], [0.01, 0.0]])
    f = strain_from_gradients(g, measure="engineering")
    assert f.e1 == pytest.approx(0.01) and f.e2 == pytest.approx(-0.01)
    assert f.angle == pytest.approx(np.pi / 4)
    # von Mises equivalent strain of in-plane pure shear with ezz = 0: 2/sqrt(3) * 0.01.
    assert f.von_mises == pytest.approx(2 / np.sqrt(3) * 0.01)


def test_two_point_extensometer():
    assert extensometer_strain((100, 50), (300, 50), (1.0, 0.0), (3.0, 0.0)) == pytest.approx(0.01)
    # Rigid rotation: no strain.
    t = np.deg2rad(30)
    a, b = np.array([0.0, 0.0]), np.array([200.0, 0.0])
    rb = np.array([200 * np.cos(t), 200 * np.sin(t)])
    assert extensometer_strain(a, b, (0, 0), rb - b) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="coincide"):
        extensometer_strain(a, a, (0, 0), (0, 0))


def test_line_extensometer_axial_and_transverse():
    p = extensometer_points((200, 100), gauge_length=200, transverse_length=60)
    assert np.allclose(p, [[100, 100], [300, 100], [200, 70], [200, 130]])
    u = 0.02 * (p[:, 0] - 200)
    v = -0.006 * (p[:, 1] - 100)
    ax, tr = extensometer_strains(p, u, v)
    assert ax == pytest.approx(0.02) and tr == pytest.approx(-0.006)


def test_virtual_strain_gauge_is_the_mean_strain_over_its_area():
    pts = grid_points((200, 300), subset_size=21, step=10)
    u = 0.01 * pts[:, 0] + 0.002 * np.sin(pts[:, 1] / 7)  # ripple averages out
    v = -0.003 * pts[:, 1]
    exx, eyy, exy, n = virtual_strain_gauge(pts, u, v, inside=Rectangle(50, 50, 250, 150),
                                            measure="engineering")
    assert n > 100
    assert exx == pytest.approx(0.01, abs=1e-9) and eyy == pytest.approx(-0.003, abs=1e-9)
