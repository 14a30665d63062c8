"""Configs as code: load `get_config()` from an experiment file and override fields by name."""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
from pathlib import Path


def load_config(path, overrides=()):
    """Run `get_config()` of a Python config file and apply "a.b=value" overrides.

    Values are Python literals (1e-3, (288, 416), True, "b0"); anything else is taken as a string.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no config file {path}")
    spec = importlib.util.spec_from_file_location(f"fishjax_config_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "get_config"):
        raise ValueError(f"{path}: a config file defines get_config()")
    cfg = module.get_config()
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r}: expected key=value")
        key, value = item.split("=", 1)
        cfg = override(cfg, key.strip().split("."), _literal(value.strip()))
    return cfg


def override(cfg, keys: list[str], value):
    """A copy of a (nested) frozen dataclass with the field at `keys` set to `value`."""
    if not dataclasses.is_dataclass(cfg):
        raise ValueError(
            f"cannot set {'.'.join(keys)}: the config holds {cfg!r} there, not fields "
            "(model=None takes the init_from weights' model: override those in a config file)"
        )
    names = {f.name for f in dataclasses.fields(cfg)}
    if keys[0] not in names:
        raise ValueError(f"{type(cfg).__name__} has no field {keys[0]!r}; fields: {sorted(names)}")
    if len(keys) == 1:
        return dataclasses.replace(cfg, **{keys[0]: value})
    return dataclasses.replace(cfg, **{keys[0]: override(getattr(cfg, keys[0]), keys[1:], value)})


def _literal(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text
