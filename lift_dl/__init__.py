"""LIFT-DL: light field tomography (Feng & Gao, Nat. Commun. 2021) in PyTorch.

* :mod:`lift_dl.geometry` - :class:`~lift_dl.geometry.LiftGeometry`, the camera (presets,
  custom lenslet angles, sensor layout, (de)serialisation, fingerprint);
* :mod:`lift_dl.operator` - :class:`~lift_dl.operator.LiftOperator`, the matched ``A`` / ``A_adjoint``;
* :mod:`lift_dl.recon` - FBP, FISTA (TV / L1), Richardson-Lucy;
* :mod:`lift_dl.models` - the DANN (A^T, then a U-net);
* :mod:`lift_dl.data`, :mod:`lift_dl.train`, :mod:`lift_dl.export`, :mod:`lift_dl.infer`,
  :mod:`lift_dl.io`, :mod:`lift_dl.report` - datasets, training, ONNX, inference, files, reports.

The ``lift`` command (:mod:`lift_dl.cli`) and ``train.py`` / ``data_gen/generate.py`` /
``export/export_onnx.py`` are thin entry points over these; see README.md.
"""
