"""vis-annotate: offline video instance segmentation annotation for self-supervised depth training."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from collections.abc import Callable
from types import ModuleType
from typing import Any

__version__ = "0.1.0"

#: Modules that moved into the package's folders: old dotted name -> the module's home now.
#: Importing an old name gives the moved module itself (one module object under two names, so
#: ``monkeypatch.setattr(vis_annotate.runner, ...)`` patches what the code runs). New code imports
#: the new names; these keep users' and older code's imports working.
MOVED: dict[str, str] = {
    "vis_annotate.annotate": "vis_annotate.run.sequence",
    "vis_annotate.inference": "vis_annotate.models.inference",
    "vis_annotate.lock": "vis_annotate.run.lock",
    "vis_annotate.merge": "vis_annotate.run.merge",
    "vis_annotate.occlusion": "vis_annotate.flow.occlusion",
    "vis_annotate.plan": "vis_annotate.run.plan",
    "vis_annotate.review": "vis_annotate.track.review",
    "vis_annotate.runner": "vis_annotate.run.runner",
    "vis_annotate.segment": "vis_annotate.models.segment",
    "vis_annotate.stages": "vis_annotate.run.stages",
    "vis_annotate.synth.drive": "vis_annotate.synth.driving.sequence",
    "vis_annotate.synth.presets": "vis_annotate.synth.rectangles.presets",
    "vis_annotate.synth.road": "vis_annotate.synth.driving.road",
    "vis_annotate.synth.scene": "vis_annotate.synth.rectangles.scene",
    "vis_annotate.synth.street": "vis_annotate.synth.driving.street",
    "vis_annotate.synth.street_presets": "vis_annotate.synth.driving.presets",
    "vis_annotate.synth.textures": "vis_annotate.synth.driving.textures",
    "vis_annotate.synth.world": "vis_annotate.synth.driving.world",
    "vis_annotate.track_config": "vis_annotate.track.config",
    "vis_annotate.track_finish": "vis_annotate.track.finish",
    "vis_annotate.weights": "vis_annotate.models.weights",
    "vis_annotate.workers": "vis_annotate.run.workers",
}


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old module name of :data:`MOVED` and loads it as the module at its new home."""

    def find_spec(self, fullname: str, path=None, target=None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def __init__(self) -> None:
        self._specs: dict[str, importlib.machinery.ModuleSpec | None] = {}

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        module = importlib.import_module(MOVED[spec.name])
        self._specs[module.__name__] = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        # The import system gave the module the old name's spec: give it back its own.
        module.__spec__ = self._specs.pop(module.__name__, module.__spec__)


if not any(isinstance(finder, _MovedModules) for finder in sys.meta_path):
    sys.meta_path.insert(0, _MovedModules())


def lazy_face(package: str, homes: dict[str, list[str]]) -> tuple[Callable[[str], Any], list[str]]:
    """The face of a folder: its public names, each imported from its module on first use.

    A package's ``__init__`` sets ``__getattr__, __all__ = lazy_face(__name__, {...})``, so
    ``from vis_annotate.track import MaskTracker`` works while importing ``vis_annotate.track.config``
    alone imports nothing heavy (and the face imports none of its modules: no import cycles).

    Args:
        package: the package's dotted name.
        homes: module name within the package -> the public names it holds.
    """
    where = {name: f"{package}.{module}" for module, names in homes.items() for name in names}

    def __getattr__(name: str) -> Any:
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(where[name]), name)

    return __getattr__, sorted(where)
