"""The quasi-static row of the reference model: limits, contact laws, energy, convergence."""

import numpy as np
import pytest
from stemflex.solver.elastica import bar_contact_state, lone_stem_peak
from stemflex.solver.hifi_beam import bending_matrix, level_crossing, node_positions
from stemflex.solver.hifi_row import RowModel, run_row, simulate_row


@pytest.fixture(scope="module")
def three_stems():
    """h/l = 0.8, s/l = 0.1: all three stems in the chain at the first peak."""
    return run_row(0.8, 0.1, 3, segments=16, max_step=0.01, keep_shapes=True)


def test_lone_stem_matches_the_exact_bar_path() -> None:
    # discrete elastica (32 segments) vs elliptic integrals: second-order error, < 0.1 %
    h = 0.65
    tr = run_row(h, 5.0, 1, segments=32)
    peak, x_peak = lone_stem_peak(1.0, h, 1.0)
    x_slip, _, _ = bar_contact_state(1.0, h, 1.0)
    assert tr.peak_fx[0] == pytest.approx(peak, rel=1e-3)
    assert tr.slip_xb[0] == pytest.approx(x_slip, rel=1e-3)
    assert tr.peak_xb[0] == pytest.approx(x_peak, rel=3e-3)  # the maximum is flat: x is less sharp
    # along the path too, before and after the peak (linear interpolation between 0.02 l steps)
    slip = tr.slip.index(True)
    xs, fx = np.asarray(tr.xb[1:slip]), np.asarray(tr.fx[1:slip])
    for a in (0.7, 0.9):
        xa, fa, _ = bar_contact_state(a, h, 1.0)
        assert np.interp(xa, xs, fx) == pytest.approx(fa, rel=2e-3)


def test_huge_spacing_gives_identical_single_stem_peaks() -> None:
    single = run_row(0.8, 5.0, 1, segments=16)
    row = run_row(0.8, 5.0, 3, segments=16)
    np.testing.assert_allclose(row.peak_fx, single.peak_fx[0], rtol=1e-9)
    np.testing.assert_allclose(np.diff(row.peak_xb), 5.0, rtol=1e-7)
    assert list(row.peak_in_contact) == [1, 1, 1]


def test_stems_never_interpenetrate(three_stems) -> None:
    model = RowModel(0.8, 0.1, 3, 16)
    worst = 0.0
    for shapes in three_stems.shapes:
        for i in range(2):
            x, y = shapes[i, 1:, 0], shapes[i, 1:, 1]
            xn, yn = shapes[i + 1, :, 0], shapes[i + 1, :, 1]
            below = y <= yn[-1]
            worst = min(worst, float(np.min(np.interp(y[below], yn, xn) - x[below], initial=np.inf)))
    # penalty contact: overlap = force / kappa, forces here < 5 EI/l^2
    assert worst > -5.0 / model.kappa
    assert worst < 0.0  # the stems do touch


def test_bar_force_is_normal_to_the_stem(three_stems) -> None:
    checked = 0
    for shapes, fx, fy, front in zip(
        three_stems.shapes, three_stems.fx, three_stems.fy, three_stems.front, strict=True
    ):
        if front < 0 or fx < 1e-3:
            continue
        x, y = shapes[front, :, 0], shapes[front, :, 1]
        j = min(int(np.searchsorted(y, 0.8)) - 1, len(y) - 2)  # segment crossing the bar height
        tangent = np.array([x[j + 1] - x[j], y[j + 1] - y[j]])
        force_on_stem = np.array([fx, -fy])
        # the blend at nodes turns the normal over 0.1 ds: allow the angle step between segments
        cos = abs(force_on_stem @ tangent) / np.linalg.norm(force_on_stem) / np.linalg.norm(tangent)
        assert cos < 0.05
        checked += 1
    assert checked > 10


def test_work_of_the_bar_equals_stored_energy_before_the_first_slip() -> None:
    tr = run_row(0.8, 0.1, 3, segments=16, max_step=0.002, keep_shapes=True)
    first_slip = tr.slip.index(True)
    xs, fx = np.asarray(tr.xb[: first_slip + 1]), np.asarray(tr.fx[: first_slip + 1])
    work = float(np.sum(0.5 * (fx[1:] + fx[:-1]) * np.diff(xs)))
    shapes = tr.shapes[first_slip]
    k = bending_matrix(16)
    energy = 0.0
    for i in range(3):
        theta = np.arctan2(np.diff(shapes[i, :, 0]), np.diff(shapes[i, :, 1]))
        energy += 0.5 * theta @ k @ theta
    # the penalty stores force^2 / (2 kappa) ~ 1e-4; the trapezoid rule errs by ~ step^2 * Fx''
    assert work == pytest.approx(energy, rel=2e-3)
    assert max(tr.fx[: first_slip + 1]) > 1.0


def test_first_peak_is_before_the_slip_and_slip_is_exact(three_stems) -> None:
    slip = three_stems.slip.index(True)
    model = RowModel(0.8, 0.1, 3, 16)
    shapes = three_stems.shapes[slip]
    # at the slip state the front stem's tip is at the bar
    assert shapes[0, -1, 1] == pytest.approx(0.8, abs=1e-12)
    assert shapes[0, -1, 0] == pytest.approx(three_stems.xb[slip], abs=1e-9)
    assert three_stems.peak_xb[0] < three_stems.xb[slip]
    assert three_stems.peak_fx[0] > three_stems.fx[slip]
    assert three_stems.peak_in_contact[0] == 3
    assert model.h == 0.8


def test_peaks_repeat_while_the_chain_ahead_is_complete() -> None:
    # 5 stems, chain of 2 at each peak: peaks 1..4 see the same row ahead; the last has no neighbour
    tr = run_row(0.85, 0.3, 5, segments=16)
    assert list(tr.peak_in_contact) == [2, 2, 2, 2, 1]
    np.testing.assert_allclose(tr.peak_fx[:4], tr.peak_fx[0], rtol=1e-6)
    assert tr.peak_fx[4] < 0.9 * tr.peak_fx[0]


def test_mesh_convergence_of_the_peaks() -> None:
    peaks = [run_row(0.8, 0.1, 3, segments=n, first_only=True).peak_fx[0] for n in (16, 32)]
    # second order: the 32-segment peak is within 0.2 % of the 16-segment one
    assert abs(peaks[1] / peaks[0] - 1.0) < 2e-3


def test_physical_units_scale_with_ei_over_l_squared() -> None:
    a = simulate_row(180.0, 144.0, 18.0, 3, 63000.0, segments=16, max_step_mm=3.6)
    b = simulate_row(90.0, 72.0, 9.0, 3, 63000.0 * 2.0, segments=16, max_step_mm=1.8)
    np.testing.assert_allclose(b.fx_peaks_n, a.fx_peaks_n * 8.0, rtol=1e-9)
    np.testing.assert_allclose(b.fx_peak_x_mm, a.fx_peak_x_mm / 2.0, rtol=1e-9)


@pytest.mark.parametrize(("curve", "radius", "on_cap"), [("spline", 0.0, False), ("blend", 0.0, False),
                                                        ("spline", 0.04, False), ("spline", 0.04, True)])
def test_level_crossing_derivatives_match_finite_differences(curve: str, radius: float, on_cap: bool) -> None:
    theta = np.linspace(0.05, 0.6, 8)
    _, y = node_positions(theta, 0.0)
    # on_cap: a round bar's centre between the tip's offset point and the top of the circle round the tip
    level = y[-1] + radius * 0.5 * (np.sin(theta[-1]) + 1.0) if on_cap else 0.5
    eps = 1e-6

    def at(th: np.ndarray, yy: float = level):
        return level_crossing(th, 0.0, yy, curve=curve, radius=radius)

    lc = at(theta)
    grad = [(at(theta + eps * e).x - at(theta - eps * e).x) / (2 * eps) for e in np.eye(8)]
    hess = [(at(theta + eps * e).grad - at(theta - eps * e).grad) / (2 * eps) for e in np.eye(8)]
    slope = (at(theta, level + eps).x - at(theta, level - eps).x) / (2 * eps)
    cross = (at(theta, level + eps).grad - at(theta, level - eps).grad) / (2 * eps)
    np.testing.assert_allclose(lc.grad, grad, atol=1e-8)
    np.testing.assert_allclose(lc.hess, hess, atol=1e-7)
    assert lc.dx_dy == pytest.approx(slope, abs=1e-8)
    np.testing.assert_allclose(lc.d2x_dtheta_dy, cross, atol=1e-6)
    if radius == 0.0:
        assert y[lc.segment] - 0.1 / 8 <= level <= y[lc.segment + 1] + 0.1 / 8

def _spline_points(nodes: np.ndarray, per_piece: int = 200) -> np.ndarray:
    """Dense points of the quadratic B-spline of a node polygon (straight first and last half segments),
    built from the node coordinates alone, independently of the model's own crossing code."""
    mids = 0.5 * (nodes[1:] + nodes[:-1])
    u = np.linspace(0.0, 1.0, per_piece)[:, None]
    pieces = [nodes[0] + u * (mids[0] - nodes[0])]
    for j in range(len(mids) - 1):
        pieces.append((1 - u) ** 2 * mids[j] + 2 * u * (1 - u) * nodes[j + 1] + u**2 * mids[j + 1])
    pieces.append(mids[-1] + u * (nodes[-1] - mids[-1]))
    return np.vstack(pieces)  # in order from the base to the tip


def test_round_bar_touches_at_its_radius_and_pushes_along_the_normal() -> None:
    radius = 0.05
    tr = run_row(0.75, 0.1, 3, segments=16, max_step=0.01, keep_shapes=True, bar_radius=radius)
    side = tip = 0
    for shapes, xb, fx, fy, front in zip(tr.shapes, tr.xb, tr.fx, tr.fy, tr.front, strict=True):
        if front < 0 or fx < 1e-2:
            continue
        pts = _spline_points(shapes[front])
        d = np.hypot(pts[:, 0] - xb, pts[:, 1] - 0.75)
        k = int(np.argmin(d))
        # the stem's surface touches the bar's circle (sampling resolution ~ 1e-4 of a segment)
        assert d[k] == pytest.approx(radius, abs=2e-5)
        # the bar's force on the stem (fx, -fy) points from the bar's centre to the touched point: on
        # the stem's side that is its normal, at the tip (the bar rolling over it) the line to the tip
        force = np.array([fx, -fy]) / np.hypot(fx, fy)
        assert force @ (pts[k] - [xb, 0.75]) / d[k] > 1.0 - 1e-4
        if k < len(pts) - 1:
            tangent = pts[k + 1] - pts[k - 1]
            assert abs(force @ tangent) / np.linalg.norm(tangent) < 1e-3
            side += 1
        else:
            tip += 1
    assert side > 10 and tip > 0
    point = run_row(0.75, 0.1, 3, segments=16, max_step=0.01)
    assert tr.peak_fx[0] > point.peak_fx[0]  # a round bar touches lower on the stem: a shorter lever


def test_round_bar_converges_to_the_point_bar() -> None:
    point = run_row(0.7, 5.0, 1, segments=16)
    same = run_row(0.7, 5.0, 1, segments=16, bar_radius=0.0)
    assert same.peak_fx[0] == point.peak_fx[0] and same.xb == point.xb  # R = 0 is the point bar
    p1, p2 = (run_row(0.7, 5.0, 1, segments=16, bar_radius=r).peak_fx[0] for r in (2e-4, 4e-4))
    # smooth in R: the peak moves linearly away from the point bar's
    assert abs(p1 / point.peak_fx[0] - 1.0) < 1e-3
    assert (p2 - point.peak_fx[0]) / (p1 - point.peak_fx[0]) == pytest.approx(2.0, rel=0.05)


def test_round_bar_work_equals_stored_energy_before_the_first_slip() -> None:
    tr = run_row(0.7, 5.0, 1, segments=16, max_step=0.002, keep_shapes=True, bar_radius=0.03)
    first_slip = tr.slip.index(True)
    xs, fx = np.asarray(tr.xb[: first_slip + 1]), np.asarray(tr.fx[: first_slip + 1])
    work = float(np.sum(0.5 * (fx[1:] + fx[:-1]) * np.diff(xs)))
    shapes = tr.shapes[first_slip]
    theta = np.arctan2(np.diff(shapes[0, :, 0]), np.diff(shapes[0, :, 1]))
    energy = 0.5 * theta @ bending_matrix(16) @ theta
    assert work == pytest.approx(energy, rel=2e-3)


def test_spline_surface_peaks_converge_where_the_blended_polyline_does_not() -> None:
    # deep bar, 4 stems in the chain: the polyline's normal jumps at every node and Fx(x) is a
    # saw-tooth whose top moves with the mesh; the spline's peak moves < 0.2 % per doubling
    def peak(n: int, curve: str) -> float:
        return run_row(0.55, 0.15, 4, segments=n, first_only=True, curve=curve).peak_fx[0]

    spline = [peak(n, "spline") for n in (16, 32)]
    blend = [peak(n, "blend") for n in (16, 32)]
    assert abs(spline[1] / spline[0] - 1.0) < 2e-3
    assert abs(blend[1] / blend[0] - 1.0) > 2.0 * abs(spline[1] / spline[0] - 1.0)
