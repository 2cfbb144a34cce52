"""Evaluation of pose estimation and tracking on a BOP-format dataset (``pipelines/evaluate.py`` calls this).

Estimation (:func:`evaluate`, ``track=False``): every target of the dataset (``test_targets_bop19.json``
when present, else every ground-truth instance with ``visib_fract >= min_visib_fract``; with
``split``, only the objects of that split in ``objects.json``) is estimated with
:meth:`PoseEstimator.register_observation` from its detection:

* ``detections="gt"``: the ground-truth visible mask (``mask_visib``), else its ``bbox_visib``;
* ``detections=FILE``: a BOP default-detections JSON; a target takes the detection of its object
  in its image whose box overlaps its ground-truth ``bbox_visib`` most (highest score when the
  dataset has no boxes); a target without a detection counts as a failure (errors infinite).

Tracking (``track=True``): each scene is a sequence (views = frames); the objects visible in the
first frame are initialised from their ground-truth poses and tracked with :class:`PoseTracker`
through the remaining frames (``max_frames``); errors are computed on every later frame where the
object is visible (``visib_fract >= min_visib_fract``). With ``loss_threshold``, lost objects are
re-registered from their ground-truth masks (the ``gt`` detections).

Errors and summaries: :mod:`inference.scoring` (ADD, ADD-S, rotation and translation errors, MSSD, MSPD, VSD;
AUCs, 0.1d recalls, BOP'19 AR). The loops: :mod:`inference.eval_run`; detections: :mod:`inference.detections`;
the files written: :mod:`inference.report`.

Outputs in ``out``:

* ``fpsynth_{dataset}-{split}.csv``: estimates in the BOP results format (:mod:`dataset.results`);
* ``metrics.json`` (replaced atomically, so a reader never sees half of it): ``{"mode", "dataset", "n_targets", "n_estimated", "metrics": {...}, "per_object": {...},
  "failures": [...], "settings": {...}, "gt_rotations_projected"}`` (tracking adds ``"per_frame"`` and
  ``"tracking_hz"``; ``gt_rotations_projected``: the reader's count and largest deviation of ground-truth
  rotations it projected onto SO(3), :attr:`dataset.reader.BopDataset.projected_rotations`, or null);
* ``per_object.csv`` and ``per_object.md``: the summary per obj_id;
* ``errors.csv``: one row per target (tracking: per frame and object);
* ``overlays/{scene:06d}_{im:06d}.png``: ground-truth contours in green, estimates in magenta.

Device: ``device="auto"`` (the default) runs on CUDA when torch sees a GPU, else on the CPU; the first log
line says which, with the work per target (hypotheses x iterations). Progress: ``progress=True`` shows a tqdm
bar over targets (tracking: frames) with the running mean ADD-S and its AUC; without it, ``log`` gets a line
per image (tracking: every 10 frames) with the same running numbers.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from dataset.reader import BopDataset
from dataset.results import read_detections
from inference.estimator import PoseEstimator
from inference.eval_run import EvalOptions, EvalRun, Log, estimate_targets, track_sequences
from inference.report import write_report
from inference.scoring import EvalObjects
from posenet.device import resolve_device


def evaluate(
    dataset: str | Path,
    refiner: str | Path | None,
    ranker: str | Path | None,
    out: str | Path,
    *,
    estimator: PoseEstimator | None = None,
    split: str | None = None,
    detections: str | Path = "gt",
    track: bool = False,
    max_targets: int | None = None,
    max_frames: int | None = None,
    device: str = "auto",
    n_views: int | None = None,
    n_inplane: int | None = None,
    iterations: int | None = None,
    track_iterations: int | None = None,
    loss_threshold: float | None = None,
    batch_size: int | None = None,
    scenes_dir: str | None = None,
    min_visib_fract: float = 0.1,
    max_points: int = 2000,
    max_overlays: int = 10,
    log: Log | None = None,
    progress: bool = False,
    models: Mapping[int, Any] | None = None,
) -> dict[str, Any]:
    """Evaluate estimation (or tracking) on ``dataset`` and write the outputs to ``out``; returns ``metrics.json``'s dict.

    ``refiner`` and ``ranker`` are exported model folders, unused when ``estimator`` is given.
    ``max_targets`` caps the targets (tracking: the objects per sequence); ``max_frames`` the
    frames per sequence. ``device``: ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"`` or
    ``"cuda:N"``. ``n_views``, ``n_inplane``, ``iterations``, ``track_iterations``: None takes the networks'
    preprocessing profile's (``posenet.profiles``; ``fpsynth``: 42, 12, 5, 1). Other arguments: see the module
    docstring and :class:`PoseEstimator`. ``models``: meshes the estimator is given instead of the dataset's, by
    obj_id (anything ``load_mesh`` takes: a reconstructed ``ModelFreeObject``, a mesh file in metres); the errors
    are still measured with the dataset's models, so a reconstruction is scored against the ground truth.
    """
    ds = BopDataset(dataset, scenes_dir)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    opts = EvalOptions(split=split, detections=detections, track=track, max_targets=max_targets,
                       max_frames=max_frames, loss_threshold=loss_threshold, min_visib_fract=min_visib_fract,
                       max_points=max_points, max_overlays=max_overlays)
    estimator, why = _estimator(estimator, refiner, ranker, device, n_views=n_views, n_inplane=n_inplane,
                                iterations=iterations, batch_size=batch_size)
    if track_iterations is None:
        track_iterations = estimator.profile.track_iterations
    obj_ids = ds.split_objects(split) if split else None
    settings = _settings(ds, estimator, opts, refiner, ranker, models)
    run = EvalRun(ds, estimator, EvalObjects(ds, max_points, models), out, opts, log, progress)
    on = f"on {estimator.device}" + (f" ({why})" if why else "")
    if track:
        settings.update(track_iterations=track_iterations, loss_threshold=loss_threshold, max_frames=max_frames)
        result = _track(run, on, obj_ids, track_iterations)
    else:
        result = _estimate(run, on, obj_ids)
    return write_report(out, ds, "tracking" if track else "estimation", result, settings)


def _estimator(estimator: PoseEstimator | None, refiner: str | Path | None, ranker: str | Path | None, device: str,
               **kwargs: Any) -> tuple[PoseEstimator, str | None]:
    """The estimator to evaluate (the given one, else one built from the exported folders on ``device``) and why
    it runs where it does (``device="auto"``'s reason; None for a given estimator, which runs where it was built)."""
    device, why = resolve_device(device)
    if estimator is not None:
        return estimator, None
    if refiner is None or ranker is None:
        raise ValueError("evaluate: give exported refiner and ranker folders, or an estimator")
    return PoseEstimator.from_pretrained(refiner, ranker, device=device, **kwargs), why


def _settings(ds: BopDataset, est: PoseEstimator, opts: EvalOptions, refiner: str | Path | None,
              ranker: str | Path | None, models: Mapping[int, Any] | None) -> dict[str, Any]:
    """``metrics.json``'s ``settings``: what was evaluated, with what and how."""
    return {"dataset": str(ds.root), "scenes_dir": ds.scenes_dir.name, "split": opts.split,
            "detections": str(opts.detections), "n_views": est.n_views, "n_inplane": est.n_inplane,
            "iterations": est.iterations, "hypotheses": len(est.rotations), "device": str(est.device),
            "refiner": None if refiner is None else str(refiner), "ranker": None if ranker is None else str(ranker),
            "min_visib_fract": opts.min_visib_fract, "max_points": opts.max_points,
            "estimate_models": sorted(int(k) for k in (models or {}))}


def _estimate(run: EvalRun, on: str, obj_ids: set[int] | None) -> dict[str, Any]:
    """The estimation run: its targets (of ``obj_ids``, None: all) and detections, a first log line, the loop."""
    ds, est, opts = run.ds, run.est, run.opts
    targets = ds.targets(obj_ids, opts.min_visib_fract)
    if opts.max_targets is not None:
        targets = targets[:opts.max_targets]
    if not targets:
        raise ValueError(f"{ds.root}: no targets to evaluate (split={opts.split!r}, "
                         f"min_visib_fract={opts.min_visib_fract})")
    dets = None if str(opts.detections) == "gt" else read_detections(opts.detections)
    if run.log:
        run.log(f"estimating {len(targets)} target(s) of {ds.name} {on}: {len(est.rotations)} hypotheses "
                f"({est.n_views} views x {est.n_inplane} in-plane) x {est.iterations} refinement "
                "iteration(s) each")
    return estimate_targets(run, targets, dets)


def _track(run: EvalRun, on: str, obj_ids: set[int] | None, iterations: int) -> dict[str, Any]:
    """The tracking run (of ``obj_ids``, None: all): a first log line, the loop over the sequences."""
    if run.log:
        run.log(f"tracking {run.ds.name} {on}: {iterations} refinement iteration(s) per object and frame")
    return track_sequences(run, obj_ids, iterations)
