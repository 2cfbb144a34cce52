"""FoundationPose's released networks (NVlabs/FoundationPose): their run folders, key layout and import.

* :mod:`posenet.released.runs`: a released run folder (``model_best.pth`` + ``config.yml``), read and checked
  (:func:`read_run`) and written (:func:`write_run`, our weights in the released layout);
* :mod:`posenet.released.keymap`: the mapping between the released key layout and ours, both ways, and its
  four transforms (bias folding, renames, positional buffer, rotation sign);
* :mod:`posenet.released.importer`: runs -> exported folders with the ``foundationpose`` profile, the source and
  the licence (:func:`import_foundationpose`; the command is ``pipelines/import_foundationpose.py``).

Facts about the released code were read from its public repository; none of its code or weights is part of
this project, and nothing is downloaded.
"""
from posenet.released.importer import LICENCE, import_foundationpose, import_run
from posenet.released.keymap import ReleasedLayoutError, to_ours, to_released
from posenet.released.runs import ReleasedRun, ReleasedRunError, read_run, write_run

__all__ = ["LICENCE", "ReleasedLayoutError", "ReleasedRun", "ReleasedRunError", "import_foundationpose",
           "import_run", "read_run", "to_ours", "to_released", "write_run"]
