"""What training and inference share, so that neither reaches into the other:

* ``posenet.models``: the networks (refiner, ranker) and their registry (architectures and variants);
* ``posenet.export``: the exported-model folder, written and read (one owner of ``config.json``: crop ratio,
  normalisers, depth filters, render backend, preprocessing profile); ``posenet.net_input``: its input contract,
  :class:`posenet.net_input.NetInput`; ``posenet.onnx_export``: the optional ONNX file and its check;
* ``posenet.pose_update``: the one pose update and its inverse, the training targets (the rotation bound is
  the refiner's own argument);
* ``posenet.crops``: pose-conditioned windows and their intrinsics, image crops, normalised xyz maps;
* ``posenet.depth``: the observed-depth filters and their settings (``DepthFilterSpec``);
* ``posenet.render``: the render-backend protocol and registry (``warp``), the one place meshes are registered
  into a renderer (``MeshSet``), and the network input made from a render;
* ``posenet.profiles``: preprocessing profiles (``fpsynth``, the default of exports that name none, and
  ``foundationpose``, the released FoundationPose code's);
* ``posenet.released``: FoundationPose's released runs (``model_best.pth`` + ``config.yml``), read and checked, the
  key mapping to the ``foundationpose_*`` architectures both ways, and their import as exported folders.

Subpackages are imported explicitly (``from posenet.export import load_exported``), so importing ``posenet``
pulls in nothing heavy.

Layer rule (tests/test_layers.py): ``posenet`` imports ``dataset`` and ``geometry`` only; ``training`` and
``inference`` both stand on it and never import each other.
"""
