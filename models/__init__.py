"""Shipped models, installed as the package data ``catheter_drake.models`` (read them with
:func:`catheter_drake.resources.model_path`): ``catheters/``, ``environments/``,
``scenarios/``, ``hardware/``, ``axes/``, ``teleop/`` (YAML, SI units)."""
