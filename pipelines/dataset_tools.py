"""Dataset tools: merge generated folders, split train/val by object, recompute the shard index.

    python pipelines/dataset_tools.py merge OUT IN1 IN2 [...] [--link]
    python pipelines/dataset_tools.py split --dataset DIR [--val-fraction F] [--seed S] [--shards]
    python pipelines/dataset_tools.py reindex --dataset DIR
    python pipelines/dataset_tools.py models --dataset DIR
    python pipelines/dataset_tools.py export-megapose DIR --out OUT      (or --dataset DIR)

merge is the one tool that takes datasets as positional arguments (an output and several inputs); the others
take --dataset DIR.

merge renumbers scenes and merges models by (asset, size); split writes DIR/splits.json (per split: sample
key -> instance indices) and with --shards DIR/splits/{train,val}/*.tar; without --val-fraction it uses the
library's split recorded in objects.json. models rewrites DIR/models from the dataset's library (datasets made
before texture variants' models carried their textures). export-megapose writes the views of DIR/shards as
MegaPose / happypose webdataset shards in OUT (resumable; layout in dataset/megapose.py and
docs/dataset_format.md). See dataset/tools.py for the formats.
"""
from __future__ import annotations

import argparse
from pathlib import Path


from datagen.runs.models import rewrite_models
from dataset.tools import merge_datasets, reindex, split_by_object
from dataset.layout import DatasetLayout
from dataset.megapose import export_megapose
from geometry.errors import UserError
from pipelines import cli


def _dataset_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True, help="dataset folder")


@cli.command
def main(argv: list[str] | None = None) -> int:
    p = cli.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    m = sub.add_parser("merge", help="merge dataset folders into a new one")
    m.add_argument("out", type=Path)
    m.add_argument("inputs", type=Path, nargs="+")
    m.add_argument("--link", action="store_true", help="hard-link image files instead of copying them")
    s = sub.add_parser("split", help="train/val split by object")
    _dataset_arg(s)
    s.add_argument("--val-fraction", type=cli.fraction, default=None,
                   help="share of original assets held out for val (default: the library's split)")
    s.add_argument("--seed", type=cli.nonneg_int, default=0, help="seed of the --val-fraction draw")
    s.add_argument("--shards", action="store_true", help="also write per-split shards under DIR/splits/")
    r = sub.add_parser("reindex", help="recompute shards/index.json from the shard files")
    _dataset_arg(r)
    mo = sub.add_parser("models", help="rewrite DIR/models (PLY, textures, models_info.json) from the library")
    _dataset_arg(mo)
    e = sub.add_parser("export-megapose", help="write the views as MegaPose / happypose webdataset shards")
    e.add_argument("dir", type=Path, nargs="?", default=None, help="dataset folder (or --dataset DIR)")
    e.add_argument("--dataset", type=Path, default=None, help=argparse.SUPPRESS)
    e.add_argument("--out", type=Path, required=True, help="output folder of the MegaPose shards")
    cli.add_debug_flag(p)
    a = p.parse_args(argv)
    if a.command == "export-megapose":
        if a.dir is not None and a.dataset is not None and a.dir != a.dataset:
            raise UserError(f"the dataset is given twice with different values: {a.dir} and {a.dataset}")
        a.dataset = a.dataset or a.dir
        cli.require(a, "dataset", "the dataset folder to export")
        from tqdm import tqdm

        summary = export_megapose(a.dataset, a.out, progress=lambda names: tqdm(names, unit="shard"))
        print("\n".join(summary.lines()))
        return 0
    if a.command != "merge":
        a.dir = a.dataset
    if a.command == "merge":
        print("\n".join(merge_datasets(a.out, a.inputs, link=a.link).lines()))
    elif a.command == "split":
        result = split_by_object(a.dir, val_fraction=a.val_fraction, seed=a.seed, shards=a.shards)
        for name, c in result["counts"].items():
            print(f"{name}: {len(result['assets'][name])} assets, {len(result['obj_ids'][name])} obj_ids, "
                  f"{c['instances']} instances in {c['samples']} samples")
        print(f"wrote {DatasetLayout(a.dir).splits_file}" + (f" and {DatasetLayout(a.dir).splits}/" if a.shards else ""))
    elif a.command == "models":
        ids = rewrite_models(a.dir)
        print(f"rewrote {len(ids)} models in {DatasetLayout(a.dir).models}")
    else:
        index = reindex(a.dir)
        print(f"{len(index.shards)} shards, {index.count} samples: wrote {DatasetLayout(a.dir).shard_index}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
