"""The package's public names: the front door's ``__all__`` and every subpackage's."""

import importlib

import mfpc_casadi as mc

#: The subpackages, lowest layer first (the order tests/test_architecture.py enforces).
LAYERS = ("core", "model_free", "flatness", "optimal_control", "controllers", "design", "engine", "learning",
          "plants", "comparison", "codegen", "benchmarks", "reproduce")


def public_names() -> dict[str, object]:
    """``{qualified name: object}``: ``mc.X`` for the front door, ``mc.sub.X`` for the rest (each
    object once, under its shortest name)."""
    out, seen = {}, set()
    for module in [mc] + [importlib.import_module(f"mfpc_casadi.{sub}") for sub in LAYERS]:
        prefix = "" if module is mc else module.__name__.removeprefix("mfpc_casadi.") + "."
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name)
            if id(obj) not in seen:
                seen.add(id(obj))
                out[prefix + name] = obj
    return out
