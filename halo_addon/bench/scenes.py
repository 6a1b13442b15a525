"""The benchmark scenes S1–S6 of DESIGN §4, and their targets.

S1–S4 and S6 put the sun at azimuth 90° (world +X, the image centre column), the frame of the
independent references in ``shared/reference/independent_mc``; S5 is the paper's set-up
(sun on the horizon along +Y, c-axis along world +X, rotation about the c-axis only), in its
three published laws. Monochrome n = 1.31 except S6 (16 wavelengths over 390–780 nm).
"""

from __future__ import annotations

import math

from ..core.scene import AxisLaw, Optics, Orientation, Population, Scene, Sun
from ..core.scene_json import scene_from_dict

#: Refractive index of the monochrome scenes.
N_ICE = 1.31
#: Wavelengths of the spectral mixture S6.
S6_WAVELENGTHS = 16
#: Solar disk of every scene, degrees.
DISK_DEG = 0.53
#: Crystal of the paper's case (the paper gives no shape; examples/paper_figures.py uses columns of aspect 2).
S5_ASPECT = 2.0


def _json_scene(elevation_deg, populations, spectral=None):
    d = {"sun": {"elevation_deg": elevation_deg, "azimuth_deg": 90.0, "disk_diameter_deg": DISK_DEG},
         "populations": populations}
    if spectral:
        d["spectral"] = spectral
    else:
        d["refractive_index"] = N_ICE
    return scene_from_dict(d)


def _paper_scene(law_x):
    fixed = AxisLaw("normal", 0.0, 0.0)
    pop = Population(S5_ASPECT, Orientation("axes", axes=(law_x, fixed, fixed)), 1.0)
    return Scene(sun=Sun(0.0, 0.0, math.radians(DISK_DEG)), populations=(pop,), optics=Optics(refractive_index=N_ICE))


def build_scenes():
    """All benchmark scenes, in order: ``{name: (Scene, description)}``."""
    return {
        "S1": (_json_scene(20.0, [{"aspect": 1.0, "orientation": "random", "weight": 1}]),
               "random columns, aspect 1"),
        "S2": (_json_scene(20.0, [{"aspect": 0.2, "orientation": "plate", "tilt_sigma_deg": 1.0, "weight": 1}]),
               "plates, aspect 0.2, tilt σ 1°, sun 20°"),
        "S3": (_json_scene(25.0, [{"aspect": 2.0, "orientation": "column", "tilt_sigma_deg": 1.0, "weight": 1}]),
               "singly oriented columns, aspect 2, σ 1°, sun 25°"),
        "S4": (_json_scene(10.0, [{"aspect": 2.0, "orientation": "parry", "tilt_sigma_deg": 0.5, "weight": 1}]),
               "Parry columns, aspect 2, σ 0.5°, sun 10°"),
        "S5u": (_paper_scene(AxisLaw("uniform")), "paper's case, ξx uniform (Fig. 10)"),
        "S5n1.0": (_paper_scene(AxisLaw("normal", 0.0, 1.0)), "paper's case, ξx normal σ 1.0 rad (Fig. 11)"),
        "S5n0.5": (_paper_scene(AxisLaw("normal", 0.0, 0.5)), "paper's case, ξx normal σ 0.5 rad (Fig. 12)"),
        "S6": (_json_scene(25.0, [
            {"aspect": 1.0, "orientation": "random", "weight": 0.5},
            {"aspect": 0.2, "orientation": "plate", "tilt_sigma_deg": 1.0, "weight": 0.3},
            {"aspect": 2.0, "orientation": "column", "tilt_sigma_deg": 1.0, "weight": 0.2},
        ], spectral=S6_WAVELENGTHS), "mixture 0.5 random aspect 1 + 0.3 plates 0.2 σ 1° + 0.2 columns 2 σ 1°, sun 25°, 16 λ"),
    }


SCENE_NAMES = tuple(build_scenes())
#: Scenes the ``paper`` method covers.
PAPER_SCENES = ("S5u", "S5n1.0", "S5n0.5")


def is_random_only(scene):
    """True when every population is ``random`` (the table method ignores its orientation count)."""
    return all(p.orientation.kind == "random" for p in scene.populations)


def targets(name):
    """DESIGN §4 targets: ``{"renderer": (error, seconds), "speed_accuracy": (error, seconds, ratio)}``.

    Errors are fractions at the standard metric; S5 has none (its row: the paper's error floor).
    """
    if name == "S1":
        return {"renderer": (0.005, 1.0), "speed_accuracy": (0.002, 0.5, 1000.0)}
    if name in PAPER_SCENES:
        return {}
    return {"renderer": (0.01, 10.0), "speed_accuracy": (0.005, 5.0, 100.0)}
