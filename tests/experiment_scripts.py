"""Load a script of experiments/ as a module, so a test calls its main() in-process."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def load_experiment(name: str):
    """The module of experiments/<name>.py (not a package: the scripts run as files)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
