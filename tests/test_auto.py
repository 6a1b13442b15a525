"""The ``auto`` planner's choices from the camera's view (DESIGN §3, issue 5 §4): evidence from physics.

Where a path class can put light is closed-form: the 60° wedge (22° halo) of randomly oriented
crystals deviates light by D_min(60°) … D_max(60°) and the 90° wedge (46° halo) by
D_min(90°) … D_max(90°), with ``D_min = 2 asin(n sin(A/2)) − A`` and the grazing-entry maximum
``D_max = 90° + asin(n sin(A − θ_c)) − A``. A camera whose view lies outside a class's range sees
none of its light, so ``auto`` must drop it; a camera that sees a ring must keep its class.
External reflection does not depend on n except through Fresnel, which bounds its colour.
Dropping classes removes non-negative maps, so its error is measured against the full render.

The probe renders use 2° tables (cheap to bake in the session's fresh cache).
"""

import dataclasses
import math

import numpy as np
import pytest

from render_cache import shared_table_cache  # noqa: F401  (autouse fixture)

from halo_addon.core import auto
from halo_addon.core.auto import PATH_FRACTION, CameraView, choose_paths, plan, planned_scene, probe_view, view_weights
from halo_addon.core.conventions import sun_direction
from halo_addon.core.optics import critical_angle_rad, fresnel_reflectance, minimum_deviation_rad
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render_table import TableQuality, render_table
from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun
from halo_addon.core.spectrum import spread_wavelengths_nm

N_ICE = 1.31
SUN_ELEVATION_DEG = 20.0
#: Table cell of every probe and render here, degrees.
TABLE_DEG = 2.0
#: A class outside its deviation range may still show this share of the view: the linear cell
#: model lets a grazing cell spread its light up to 20° (render_table.MAX_CELL_SPREAD_RAD).
LEAK_SHARE = 1e-3
#: Keep-worthy: a ring class in view carries at least this share (the 46° ring of random columns
#: is ~5% of the whole sky's light, the 22° ~28%).
RING_SHARE = 0.02
#: The probe's share of a dropped class and the same share measured at another resolution and
#: lattice: they agree to this (relative; different pixel grids, lattice noise at 2^14).
SHARE_AGREEMENT = 0.2
#: The probe's lattice noise at 2^15 (two pairs of independently shifted replicates, each pair's
#: difference undivided: between 1× and √2× the noise) against the difference to a
#: 2^17-orientation map that contains the same 2^15 points (0.87× to 1× the noise as it falls as
#: N^-1/2 to N^-1): within this factor either way.
NOISE_FACTOR = 1.5

#: known_values.md quotes the wedge ranges to 0.001°–0.01°.
KNOWN_VALUE_DEG = 0.01

SUN = sun_direction(math.radians(SUN_ELEVATION_DEG), 0.0)


def _aim(angle_deg):
    """Direction ``angle_deg`` from the sun, level with it (turned about the axis ⊥ sun, horizontal)."""
    side = np.cross([0.0, 0.0, 1.0], SUN)
    side /= np.linalg.norm(side)
    a = math.radians(angle_deg)
    return tuple(math.cos(a) * SUN + math.sin(a) * side)


def _camera(fov_deg, angle_deg, width=640, height=640):
    return CameraView(math.radians(fov_deg), width, height, _aim(angle_deg))


def _scene(population, optics=None):
    return Scene(Sun(math.radians(SUN_ELEVATION_DEG)), (population,), optics or Optics(refractive_index=N_ICE))


RANDOM = _scene(Population(1.0, Orientation("random")))
PLATES = _scene(Population(0.2, Orientation("plate", tilt_sigma_rad=math.radians(1.0))))
COLUMNS = _scene(Population(2.0, Orientation("column", tilt_sigma_rad=math.radians(1.0))))


def _view_angles_deg(camera):
    """Angles from the sun of every pixel of the camera's (probe-size) view, degrees."""
    d = auto.probe_projection(camera).pixel_directions()
    return np.degrees(np.arccos(np.clip(d @ SUN, -1.0, 1.0)))


def _wedge_range_deg(apex_deg, n=N_ICE):
    """(D_min, D_max) of a prism wedge for rays in a principal plane, degrees."""
    apex = math.radians(apex_deg)
    d_min = minimum_deviation_rad(apex, n)
    d_max = math.pi / 2 + math.asin(n * math.sin(apex - critical_angle_rad(n))) - apex
    return math.degrees(d_min), math.degrees(d_max)


@pytest.fixture(scope="module")
def probes(shared_table_cache):
    cache = shared_table_cache
    return {
        "random_sky": probe_view(RANDOM, CameraView(2.0 * math.pi, 1920, 960), TABLE_DEG, cache),
        "random_side": probe_view(RANDOM, _camera(50.0, 90.0), TABLE_DEG, cache),
        "random_140": probe_view(RANDOM, _camera(60.0, 140.0), TABLE_DEG, cache),
        "random_tele22": probe_view(RANDOM, _camera(10.0, 22.0), TABLE_DEG, cache),
        "random_wide": probe_view(RANDOM, _camera(100.0, 0.0, 640, 360), TABLE_DEG, cache),
    }


def test_wedge_ranges_closed_form():
    """The deviation ranges the tests rely on (n = 1.31) against shared/reference/known_values.md."""
    lo60, hi60 = _wedge_range_deg(60.0)
    lo90, hi90 = _wedge_range_deg(90.0)
    assert (lo60, hi60) == pytest.approx((21.839, 43.465), abs=KNOWN_VALUE_DEG)
    assert (lo90, hi90) == pytest.approx((45.733, 57.80), abs=KNOWN_VALUE_DEG)


def test_random_crystals_seen_whole_keep_the_22_and_46_degree_ring_classes(probes):
    probe = probes["random_sky"]
    assert probe.share(("60",)) > RING_SHARE and probe.share(("90",)) > RING_SHARE
    for tolerance in (0.01, 0.05, 0.1):
        kept, _ = choose_paths(probe, PATH_FRACTION * tolerance)
        assert kept is None or {"60", "90"} <= set(kept)


def test_a_view_beyond_the_60_degree_wedges_reach_drops_the_22_degree_class(probes):
    probe = probes["random_side"]
    _, hi60 = _wedge_range_deg(60.0)
    disk_deg = 0.53
    assert _view_angles_deg(_camera(50.0, 90.0)).min() > hi60 + disk_deg  # the view lies beyond 50°
    assert probe.share(("60",)) < LEAK_SHARE
    kept, dropped_share = choose_paths(probe, PATH_FRACTION * 0.01)
    assert "60" not in kept and {"reflection", "internal"} <= set(kept)
    assert dropped_share < PATH_FRACTION * 0.01


def test_a_view_140_degrees_from_the_sun_drops_both_wedges_keeps_reflection_and_internal(probes):
    probe = probes["random_140"]
    _, hi90 = _wedge_range_deg(90.0)
    assert _view_angles_deg(_camera(60.0, 140.0)).min() > hi90 + 0.53
    assert probe.share(("60", "90")) < LEAK_SHARE
    kept, _ = choose_paths(probe, PATH_FRACTION * 0.01)
    assert kept == ("reflection", "internal")


def test_a_telephoto_on_the_22_degree_ring_drops_the_46_degree_class_only(probes):
    probe = probes["random_tele22"]
    lo90, _ = _wedge_range_deg(90.0)
    assert _view_angles_deg(_camera(10.0, 22.0)).max() < lo90 - 0.53
    assert probe.share(("90",)) < LEAK_SHARE and probe.share(("60",)) > 0.5  # the ring fills the view
    kept, _ = choose_paths(probe, PATH_FRACTION * 0.01)
    assert kept == ("reflection", "60", "internal")


def test_dropped_classes_error_measured_against_the_full_render(probes, shared_table_cache):
    """Drop what the probe allows at a loose tolerance, then render the view at another size."""
    cases = [(RANDOM, _camera(100.0, 0.0, 640, 360), 0.25, probes["random_wide"]),
             (COLUMNS, _camera(100.0, 0.0, 640, 360), 0.25, None)]
    for scene, camera, tolerance, probe in cases:
        probe = probe or probe_view(scene, camera, TABLE_DEG, shared_table_cache)
        kept, predicted = choose_paths(probe, PATH_FRACTION * tolerance)
        assert kept is not None and predicted > 0.0  # something with light in view is dropped
        view = camera.projection(max_width=384)  # not the probe's 256 px
        quality = TableQuality("test", TABLE_DEG, 1 << 15)
        full = render_table(scene, view, [N_ICE], quality=quality, cache=shared_table_cache).maps[0]
        part = render_table(dataclasses.replace(scene, path_filter=kept), view, [N_ICE], quality=quality,
                            cache=shared_table_cache).maps[0]
        omega = view_weights(view, SUN)
        measured = float(np.sum(np.abs(part - full) * omega) / np.sum(full * omega))
        assert measured <= PATH_FRACTION * tolerance * (1.0 + SHARE_AGREEMENT)
        assert measured == pytest.approx(predicted, rel=SHARE_AGREEMENT)


def test_probe_lattice_noise_matches_the_noise_of_a_render(shared_table_cache):
    """Plates' sundog view: the probe's noise at 2^15 against a 2^15 map minus a 2^17 one, as the camera sees them."""
    camera = _camera(60.0, 11.0, 640, 360)
    probe = probe_view(PLATES, camera, TABLE_DEG, shared_table_cache, map_width=720)
    sphere = EquirectProjection(360, 180)  # the probe's half-size map
    few, many = (render_table(PLATES, sphere, [N_ICE], TableQuality("t", TABLE_DEG, n), shared_table_cache).maps[0]
                 for n in (probe.orientations, 1 << 17))
    view = camera.projection(max_width=256)
    few, many = view.resample(few), view.resample(many)
    omega = view_weights(view, SUN)
    measured = float(np.sum(np.abs(few - many) * omega) / np.sum(many * omega))
    assert probe.lattice_error / NOISE_FACTOR <= measured <= probe.lattice_error * NOISE_FACTOR


def test_reflection_colour_is_bounded_by_fresnel(shared_table_cache):
    """External reflection goes where it goes whatever n: only R(θ, n) changes with colour.

    So ``‖∂m_refl/∂n‖ / ‖m‖ ≤ share_refl · max_θ |∂ ln R / ∂n|``; the 22° ring's colour is far larger.
    """
    spectral = dataclasses.replace(RANDOM, optics=Optics(None, tuple(spread_wavelengths_nm(8))))
    probe = probe_view(spectral, _camera(10.0, 22.0), TABLE_DEG, shared_table_cache)
    cos_i = np.cos(np.radians(np.linspace(0.0, 89.9, 900)))
    dn = 1e-4
    dlnr = np.abs(np.log(fresnel_reflectance(cos_i, N_ICE + dn)) - np.log(fresnel_reflectance(cos_i, N_ICE - dn))) / (2 * dn)
    rate = dict(probe.colour_rate)
    assert rate["reflection"] <= probe.share(("reflection",)) * dlnr.max()
    assert rate["60"] > 10.0 * rate["reflection"]


def test_a_monochrome_scene_keeps_one_wavelength(shared_table_cache):
    a = plan(_camera(100.0, 0.0, 64, 64), 0.01, spectral=True, scene=PLATES, cache=shared_table_cache)
    assert a.wavelength_count == 1 and planned_scene(PLATES, a).optics == PLATES.optics


def test_colour_follows_the_view_a_ring_needs_more_wavelengths_than_the_sky_beside_it(shared_table_cache):
    spectral = dataclasses.replace(RANDOM, optics=Optics(None, tuple(spread_wavelengths_nm(8))))
    # Small images: map pixels over 0.5°, so the plans probe with the 2° tables used above.
    ring = plan(_camera(10.0, 22.0, 16, 16), 0.02, scene=spectral, cache=shared_table_cache)
    beside = plan(_camera(50.0, 90.0, 64, 64), 0.02, scene=spectral, cache=shared_table_cache)
    assert ring.table_resolution_deg == beside.table_resolution_deg == TABLE_DEG
    assert ring.wavelength_count > beside.wavelength_count
    assert len(planned_scene(spectral, ring).optics.wavelengths_nm) == ring.wavelength_count


def test_a_tighter_tolerance_never_drops_more(probes):
    """Kept classes grow, wavelengths and orientations never fall, as the tolerance tightens."""
    camera = CameraView(2.0 * math.pi, 1920, 960)
    probe = probes["random_wide"]
    noisy = dataclasses.replace(probe, lattice_error=0.05, colour_rate=(("reflection", 0.2), ("60", 20.0), ("90", 4.0), ("internal", 0.3)))
    spectral = dataclasses.replace(RANDOM, optics=Optics(None, (500.0, 600.0)))
    previous = None
    for tolerance in (0.5, 0.3, 0.2, 0.1, 0.05, 0.02, 0.01, 0.005):
        a = plan(camera, tolerance, scene=spectral, probe=noisy)
        kept = set(a.path_filter or auto.PATH_CLASSES)
        assert a.predicted_path_error <= PATH_FRACTION * tolerance
        if previous is not None:
            assert set(previous.path_filter or auto.PATH_CLASSES) <= kept
            assert a.wavelength_count >= previous.wavelength_count
            assert a.orientations >= previous.orientations
        previous = a
    assert previous.path_filter is None  # at 0.5% every class with light is kept


def test_bad_tolerance_is_refused():
    for bad in (0.0, 1.0, -0.1, float("nan"), "0.1"):
        with pytest.raises(ValueError, match="tolerance"):
            plan(_camera(50.0, 0.0), bad)


def test_merged_plans_keep_every_class_any_view_keeps(probes):
    """An animation's elevations are planned each; the bake must serve them all."""
    camera = _camera(10.0, 22.0)
    ring = plan(camera, 0.05, scene=RANDOM, probe=probes["random_tele22"])
    away = plan(camera, 0.05, scene=RANDOM, probe=probes["random_140"])
    assert ring.path_filter == ("reflection", "60", "internal") and away.path_filter == ("reflection", "internal")
    merged = auto.merge_plans([away, ring])
    assert merged.path_filter == ("reflection", "60", "internal")
    assert merged.orientations == max(ring.orientations, away.orientations)
    assert auto.merge_plans([ring, plan(camera, 0.05, scene=RANDOM, probe=probes["random_sky"])]).path_filter is None


def _fake_plan(trial, n=1 << 20, budget=0.01):
    return auto.AutoPlan(360, 180, 1.0, TABLE_DEG, n, 1, 0.02, 0.01, 0.0, trial_orientations=trial,
                         lattice_budget=budget)


def _fake_render(noise):
    """Renders a flat map plus noise that depends on the lattice offset (what the check sees)."""
    calls = []

    def render(quality):
        calls.append(quality)
        rng = np.random.default_rng(quality.lattice_offset)
        return np.ones((180, 360, 3), dtype=np.float32) + noise * rng.standard_normal((180, 360, 3)).astype(np.float32)

    return render, calls


def test_a_quiet_trial_is_accepted_and_averaged():
    render, calls = _fake_render(1e-3)
    rgb, check = auto.render_verified(render, _fake_plan(1 << 16), None, SUN)
    assert [q.orientations for q in calls] == [1 << 16, 1 << 16] and [q.lattice_offset for q in calls] == [0, 1]
    assert check["accepted"] and check["renders"] == 2 and check["orientations"] == 1 << 16
    # noise of one map: E|x| = σ·√(2/π); their difference's L1 / √2 reads the same
    assert check["measured_noise"] == pytest.approx(1e-3 * math.sqrt(2.0 / math.pi), rel=0.02)
    np.testing.assert_allclose(rgb, 0.5 * (render(calls[0]) + render(calls[1])), atol=1e-7)


def test_a_noisy_trial_falls_back_to_the_planned_orientations():
    render, calls = _fake_render(0.05)
    rgb, check = auto.render_verified(render, _fake_plan(1 << 16), None, SUN)
    assert not check["accepted"] and check["renders"] == 3
    assert calls[-1].orientations == 1 << 20 and calls[-1].lattice_offset == 2
    # the same decision replayed (another map size) renders without checking
    render2, calls2 = _fake_render(0.05)
    _, again = auto.render_verified(render2, _fake_plan(1 << 16), None, SUN, accepted=False)
    assert [q.orientations for q in calls2] == [1 << 20] and again["measured_noise"] is None


def test_plans_without_a_trial_bake_as_planned():
    render, calls = _fake_render(1e-3)
    _, check = auto.render_verified(render, _fake_plan(None), None, SUN)
    assert [q.orientations for q in calls] == [1 << 20] and check["renders"] == 1


@pytest.mark.parametrize("tolerance", [0.02, 0.05])
def test_a_verified_bake_meets_its_lattice_budget_against_a_converged_render(shared_table_cache, tolerance):
    """Plates' sundog view: a trial at a quarter of the planned orientations is checked by its
    own noise; whichever map results is within the lattice budget of a 2^20 render."""
    camera = _camera(60.0, 11.0, 640, 360)
    p = plan(camera, tolerance, scene=PLATES, cache=shared_table_cache)
    assert p.trial_orientations is None or p.trial_orientations <= auto.VERIFY_MAX_FRACTION * p.orientations
    assert 0.0 < p.lattice_budget <= p.tolerance
    p = dataclasses.replace(p, trial_orientations=p.orientations // 4)  # exercise the check either way
    sphere = EquirectProjection(p.map_width, p.map_height)

    def render(quality):
        maps = render_table(PLATES, sphere, [N_ICE], quality, shared_table_cache).maps[0]
        return np.repeat(maps[..., None], 3, axis=-1)

    rgb, check = auto.render_verified(render, p, camera, SUN)
    assert check["measured_noise"] > 0.0
    converged = render(TableQuality("t", p.table_resolution_deg, 1 << 20, lattice_offset=9))
    error = auto.view_difference(converged, rgb, camera, SUN)
    assert error <= p.lattice_budget
    if check["accepted"]:
        # the check bounds the mean's noise from above (the converged map's own is ~1/4 of it)
        assert error <= check["measured_noise"] * NOISE_FACTOR
