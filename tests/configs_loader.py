"""Load a config file from configs/ the way the launcher does (by path, with an optional argument)."""

import importlib.util
from pathlib import Path

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def load_config(name: str, arg=None):
    spec = importlib.util.spec_from_file_location(f"cfg_{name.replace('.', '_')}", CONFIGS / name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.get_config(arg)
