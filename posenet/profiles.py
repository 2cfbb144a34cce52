"""Preprocessing profiles: named sets of the settings that make a network's inputs and drive inference.

A network is only as good as the match between how its training crops were made and how inference
makes them. An exported folder records what it can (crop ratio, normalisers, depth filters, render
backend: :mod:`posenet.export`) and names its profile in ``input.profile``; the profile supplies the
rest and the defaults of the inference loop:

    render_backend      renderer that draws the hypothesis crops (``posenet.render.BACKENDS``)
    refine_crop_ratio   refiner window side / projected object diameter
    rank_crop_ratio     ranker window side / projected object diameter
    xyz_clip            normalised-xyz components with abs >= this zero their pixel
    depth               observed-depth filters (:class:`posenet.depth.DepthFilterSpec`)
    n_views, n_inplane  the estimator's rotation grid (icosphere viewpoints x in-plane angles)
    iterations          refiner steps per hypothesis when estimating
    track_iterations    refiner steps per frame when tracking
    recenter_mesh       the mesh is re-centred at its bounding-box centre before anything is rendered or sized,
                        and poses are un-centred on the way out (callers keep their mesh's frame)
    window              how the crop window's box is drawn (:class:`posenet.crops.WindowRule`)
    xyz_per_component   the xyz clip zeroes single components (else whole pixels)
    refine_min_depth, rank_min_depth
                        points nearer than this (camera z, metres) are invalid in that network's xyz maps
    shading             how hypothesis renders are shaded (:class:`posenet.render.shading.Shading`)

``fpsynth`` is this project's (the paper's settings, DESIGN "Paper settings", with our depth-filter
thresholds); exports written before profiles existed mean ``fpsynth``. ``foundationpose`` is the released
FoundationPose code's pre- and post-processing, which its weights were trained with (read from its public
predictors ``learning/training/predict_*.py``, ``estimater.py`` and ``Utils.py``): re-centred mesh, the
camera-axis light, per-component xyz zeroing with the scorer's 0.1 m near limit, 1 mm erosion and its bilateral
neighbour rule, the max-focal integer-edged window, 42 x 6 = 252 hypotheses and 2 tracking iterations.
The training data config (``configs/data/default.yaml``) states the same crop ratios, clip and depth filters as
``fpsynth`` (a test keeps them equal) and records ``data.profile`` in every export; with another
``data.profile`` training takes these settings from the profile (``training.profile_config``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from posenet.crops import XYZ_CLIP, WindowRule, XyzRule
from posenet.depth import DepthFilterSpec
from posenet.render import DEFAULT_BACKEND
from posenet.render.shading import Shading


@dataclass(frozen=True)
class Profile:
    """One preprocessing profile (module docstring); lengths in metres, crop ratios unitless."""

    name: str
    render_backend: str
    refine_crop_ratio: float
    rank_crop_ratio: float
    xyz_clip: float
    n_views: int
    n_inplane: int
    iterations: int
    track_iterations: int
    depth: DepthFilterSpec = field(default_factory=DepthFilterSpec)
    recenter_mesh: bool = False
    window: WindowRule = field(default_factory=WindowRule)
    xyz_per_component: bool = False
    refine_min_depth: float = 0.0
    rank_min_depth: float = 0.0
    shading: Shading = field(default_factory=Shading)

    def crop_ratio(self, role: str) -> float:
        """The window ratio of a network role (``"refiner"`` or ``"ranker"``)."""
        return self.refine_crop_ratio if _role(role) == "refiner" else self.rank_crop_ratio

    def xyz_rule(self, role: str, clip: float | None = None) -> XyzRule:
        """The normalised-xyz rule of a network role; ``clip`` overrides the profile's (an export's recorded one)."""
        near = self.refine_min_depth if _role(role) == "refiner" else self.rank_min_depth
        return XyzRule(self.xyz_clip if clip is None else float(clip), self.xyz_per_component, near)


def _role(role: str) -> str:
    if role not in ("refiner", "ranker"):
        raise ValueError(f"network role must be 'refiner' or 'ranker', got {role!r}")
    return role


PROFILES: dict[str, Profile] = {
    "fpsynth": Profile(name="fpsynth", render_backend=DEFAULT_BACKEND, refine_crop_ratio=1.2, rank_crop_ratio=1.1,
                       xyz_clip=XYZ_CLIP, n_views=42, n_inplane=12, iterations=5, track_iterations=1,
                       depth=DepthFilterSpec()),
    "foundationpose": Profile(
        name="foundationpose", render_backend=DEFAULT_BACKEND, refine_crop_ratio=1.2, rank_crop_ratio=1.1,
        xyz_clip=2.0, n_views=42, n_inplane=6, iterations=5, track_iterations=2,
        depth=DepthFilterSpec(erode=True, erode_radius=2, erode_diff_thresh=0.001, erode_ratio_thresh=0.8,
                              bilateral=True, bilateral_radius=2, bilateral_sigma_spatial=2.0,
                              bilateral_sigma_range=1.0e5, min_depth=0.001, bilateral_mean_gate=0.01,
                              bilateral_fill=True),
        recenter_mesh=True, window=WindowRule(focal="max", integer_edges=True), xyz_per_component=True,
        refine_min_depth=0.001, rank_min_depth=0.1, shading=Shading("camera_light", ambient=0.8, diffuse=0.5)),
}
"""Profile name -> :class:`Profile`."""

DEFAULT_PROFILE = "fpsynth"
"""The profile of exports that name none (all written before profiles existed)."""


def get_profile(name: str | Profile | None = None) -> Profile:
    """The profile called ``name`` (a :class:`Profile` is returned as it is; None: :data:`DEFAULT_PROFILE`)."""
    if isinstance(name, Profile):
        return name
    key = DEFAULT_PROFILE if name is None else str(name)
    if key not in PROFILES:
        raise KeyError(f"unknown preprocessing profile {key!r}; known: {sorted(PROFILES)}")
    return PROFILES[key]
