"""Name → factory registries for the swappable stages, with lazy imports.

An entry is either a callable factory or a ``"package.module:attr"`` string imported on first
use, so a stage whose module (or its heavy dependency) is missing only fails when asked for.
Other modules add stages with :func:`register_localiser` / :func:`register_correspondences`.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

from horyon.errors import HoryonInputError

Factory = Callable[..., Any] | str

LOCALISERS: dict[str, Factory] = {
    "oracle": "horyon.localise.oracle:HintLocaliser",
    "box": "horyon.localise.oracle:HintLocaliser",
    "none": "horyon.localise.oracle:WholeImageLocaliser",
    "gdino": "horyon.localise.gdino:GroundingDinoLocaliser",
    "self": "horyon.localise.self_localise:SelfLocaliser",
}

CORRESPONDENCES: dict[str, Factory] = {
    "sift": "horyon.describe.sift:SiftCorrespondences",
    "xfeat": "horyon.describe.xfeat:XFeatCorrespondences",
    "horyon": "horyon.match.dense:HoryonCorrespondences",
}

MASK_MODES = ("oracle", "predicted", "none")

#: The correspondence method ``horyon demo``, ``horyon estimate`` and ``horyon evaluate`` run when none is
#: named: the best offline method on lmo-s2 with oracle crop and mask (issue 8, docs/RESULTS.md).
DEFAULT_METHOD = "horyon"


def register_localiser(name: str, factory: Factory) -> None:
    """Add (or replace) a localiser: ``factory(**options)`` returns a :class:`~horyon.pipeline.stages.Localiser`."""
    LOCALISERS[name] = factory


def register_correspondences(name: str, factory: Factory) -> None:
    """Add (or replace) a describe + match stage: ``factory(**options)`` returns a ``Correspondences``."""
    CORRESPONDENCES[name] = factory


def resolve(factory: Factory, what: str) -> Callable[..., Any]:
    """Import a ``"module:attr"`` factory (or return a callable as is)."""
    if callable(factory):
        return factory
    module_name, _, attr = factory.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            raise HoryonInputError(f"{what} is not available in this install: module {module_name} does not exist yet") from exc
        raise
    return getattr(module, attr)


def make_localiser(name: str, **options: Any) -> Any:
    if name not in LOCALISERS:
        raise HoryonInputError(f"unknown crop mode {name!r}; expected one of {sorted(LOCALISERS)}")
    return resolve(LOCALISERS[name], f"crop mode {name!r}")(**options)


def make_correspondences(name: str, **options: Any) -> Any:
    if name not in CORRESPONDENCES:
        raise HoryonInputError(f"unknown method {name!r}; expected one of {sorted(CORRESPONDENCES)}")
    return resolve(CORRESPONDENCES[name], f"method {name!r}")(**options)
