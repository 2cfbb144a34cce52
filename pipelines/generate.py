"""Generate a synthetic 6D-pose dataset with Blender (BOP scene folders + webdataset shards).

    python pipelines/generate.py --scenes 1000                       # the paper's settings, built-in assets
    python pipelines/generate.py --scenes 2 --preset fast --dataset out/demo
    python pipelines/generate.py --scenes N --dataset DIR [--assets LIB] [--preset fast|paper] [--workers K]
                                 [--seed S] [--split train|val|all] [--ray local|auto|ADDRESS] [key=value ...]
    python pipelines/generate.py --scenes 600000 --dataset /shared/ds --ray auto    # on a Ray cluster
    python pipelines/generate.py --scenes 600000 --dataset s3://bucket/ds --assets s3://bucket/lib --ray auto
    python pipelines/generate.py --scenes 1 --sequence 60 --moving-object --preset fast --dataset out/seq
    python pipelines/generate.py --scenes N --dataset DIR --targets LIB --distractors LIB2 --preset bop \
                                 [--camera BOP/camera.json] [--match-test BOP/test]     # a BOP dataset's objects

Without --assets (and --targets) the built-in library is used, built on first use in $FPSYNTH_LIBRARY (default
~/.cache/fpsynth/library-builtin). Re-running into the same --dataset resumes (finished scenes are kept). key=value overrides any config entry,
e.g. render.samples=32 objects.count=[20,30] (see configs/generate/paper.yaml). Options and overrides are
checked before anything is written: a refused command leaves no folder behind.

Exit status (the same with --ray):
    0    every requested scene is in the dataset (finished now or before)
    1    some scenes failed: the tool says how many; their reasons are in DATASET/failures.json, and running
         the same command again retries them
    2    a user error (a bad option or override, a dataset made with other settings): one line naming it
    130  interrupted by Ctrl-C; 143: stopped by SIGTERM. Scene workers are stopped, finished scenes kept, and
         the same command resumes. Workers also die when this process is killed (SIGKILL).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


from datagen.camera_match import camera_settings
from datagen.generate import generate_dataset
from geometry.errors import ConfigError
from dataset.layout import DEFAULT_DATASET
from dataset.storage import is_url
from pipelines import cli


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", type=cli.pos_int, required=True, help="number of scenes (>= 1)")
    p.add_argument("--dataset", type=_location, default=None,
                   help="dataset folder or URL (s3://bucket/prefix; default: out/dataset)")
    p.add_argument("--assets", type=_location, default=None,
                   help="asset library, a folder or URL (default: built-in, built on first use)")
    p.add_argument("--preset", default="paper",
                   help="paper (default, 640x480, 70-90 objects), fast, or bop (with --targets)")
    p.add_argument("--workers", type=cli.pos_int, default=None, help="parallel scene workers (default: cores)")
    p.add_argument("--seed", type=cli.nonneg_int, default=0)
    p.add_argument("--split", default="train", choices=("train", "val", "all"),
                   help="train | val | all: which library assets to use")
    p.add_argument("--start", type=cli.nonneg_int, default=0, help="first scene index")
    p.add_argument("--sequence", type=cli.nonneg_int, default=0, metavar="FRAMES",
                   help="render each scene from a smooth camera trajectory of FRAMES frames (tracking sequences)")
    p.add_argument("--moving-object", action="store_true", help="with --sequence: one object also moves")
    p.add_argument("--targets", type=Path, default=None, metavar="LIB",
                   help="a BOP dataset's objects (prepare_assets.py --source bop:DIR): in every scene at their true "
                        "size under their obj_ids (targets.* overrides)")
    p.add_argument("--distractors", type=Path, default=None, metavar="LIB",
                   help="with --targets: the distractors' library (objects.* overrides; default: none)")
    p.add_argument("--camera", type=Path, default=None, metavar="BOP/camera.json",
                   help="render with this BOP camera's intrinsics and image size")
    p.add_argument("--match-test", type=Path, default=None, metavar="BOP/test",
                   help="camera distances and elevations spanning those of this BOP split's ground-truth poses")
    p.add_argument("--ray", default=None, metavar="local|auto|ADDRESS",
                   help="run scenes as Ray tasks: 'local' starts Ray here, 'auto' joins the running cluster, or a "
                        "cluster address; --dataset must then be a URL or on a filesystem every node sees")
    cli.add_debug_flag(p)
    p.add_argument("overrides", nargs="*", help="config overrides key=value")
    a = p.parse_args(argv)
    dataset = a.dataset if a.dataset is not None else DEFAULT_DATASET
    if a.sequence:
        a.overrides = [f"sequence.frames={a.sequence}", f"sequence.moving_object={a.moving_object}"] + a.overrides
    if a.distractors is not None and (a.targets is None or a.assets is not None):
        raise ConfigError("--distractors: only with --targets (and instead of --assets)")
    camera, record = camera_settings(a.camera, a.match_test)
    summary = generate_dataset(dataset, a.scenes, assets=a.distractors or a.assets, preset=a.preset,
                               overrides=camera + a.overrides, workers=a.workers, seed=a.seed,
                               split=None if a.split == "all" else a.split, start=a.start, ray=a.ray,
                               targets=a.targets, record=record, builtin_library=cli.builtin_library_dir())
    print("\n".join(summary.lines()))
    print(f"dataset: {dataset if is_url(dataset) else Path(dataset).resolve()}")
    if not summary.complete:
        print(summary.incomplete_line(), file=sys.stderr)
        return cli.EXIT_INCOMPLETE
    return cli.EXIT_OK


def _location(text: str) -> str | Path:
    """A URL as it is (``Path`` would fold its ``//``), anything else a path."""
    return text if is_url(text) else Path(text)


if __name__ == "__main__":
    raise SystemExit(main())
