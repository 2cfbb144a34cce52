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

``fpsynth`` is this project's (the paper's settings, DESIGN "Paper settings", with our depth-filter
thresholds); exports written before profiles existed mean ``fpsynth``. Another profile (say
``foundationpose``, for the released weights) is one more entry in :data:`PROFILES`. The training data
config (``configs/data/default.yaml``) states the same crop ratios, clip and depth filters as ``fpsynth``
(a test keeps them equal) and records ``data.profile`` in every export.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from posenet.crops import XYZ_CLIP
from posenet.depth import DepthFilterSpec
from posenet.render import DEFAULT_BACKEND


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


PROFILES: dict[str, Profile] = {
    "fpsynth": Profile(name="fpsynth", render_backend=DEFAULT_BACKEND, refine_crop_ratio=1.2, rank_crop_ratio=1.1,
                       xyz_clip=XYZ_CLIP, n_views=42, n_inplane=12, iterations=5, track_iterations=1,
                       depth=DepthFilterSpec()),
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
