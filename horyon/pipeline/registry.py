"""Name → stage registries: the one source of every stage vocabulary (crop, method, mask, registration).

An entry names its factory and its options dataclass, each a callable/class or a
``"package.module:attr"`` string imported on first use, so a stage whose module (or its heavy
dependency) is missing only fails when asked for. A factory is called as
``factory(config=options, **runtime)``, where ``runtime`` holds those of ``device`` and
``cache_dir`` that the entry lists. Other modules add stages with :func:`register_localiser` /
:func:`register_correspondences`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable

from horyon.errors import HoryonInputError

Factory = Callable[..., Any] | str


@dataclass(frozen=True)
class StageEntry:
    """A registered stage: its factory, its options dataclass (None: takes none) and the runtime
    arguments (``"device"``, ``"cache_dir"``) its factory accepts."""

    factory: Factory
    options: type | str | None = None
    runtime: tuple[str, ...] = ()


LOCALISERS: dict[str, StageEntry] = {
    "oracle": StageEntry("horyon.localise.oracle:HintLocaliser"),
    "box": StageEntry("horyon.localise.oracle:HintLocaliser"),
    "none": StageEntry("horyon.localise.oracle:WholeImageLocaliser"),
    "gdino": StageEntry("horyon.localise.gdino:GroundingDinoLocaliser", "horyon.localise.config:GdinoConfig", ("device", "cache_dir")),
    "self": StageEntry("horyon.localise.self_localise:SelfLocaliser", "horyon.localise.config:SelfLocaliserConfig", ("device", "cache_dir")),
}

CORRESPONDENCES: dict[str, StageEntry] = {
    "sift": StageEntry("horyon.correspond.sift:SiftCorrespondences", "horyon.correspond.config:SiftConfig"),
    "xfeat": StageEntry("horyon.correspond.xfeat:XFeatCorrespondences", "horyon.correspond.config:XFeatConfig", ("device",)),
    "horyon": StageEntry("horyon.correspond.horyon:HoryonCorrespondences", "horyon.correspond.config:HoryonMatchConfig", ("device",)),
}

MASK_MODES = ("oracle", "predicted", "none")
#: Localisers that read the prompt (the others take the caller's box or the whole image).
TEXT_LOCALISERS = ("gdino", "self")
#: ``crop`` / ``mask`` value that lets :class:`~horyon.pipeline.PoseEstimator` choose per call from
#: what the caller gives (a box or mask for both views → ``box``, else ``self``; masks → ``oracle``).
AUTO = "auto"

#: The correspondence method run when none is named: the best offline method on lmo-s2 with oracle
#: crop and mask (docs/RESULTS.md).
DEFAULT_METHOD = "horyon"


def register_localiser(name: str, factory: Factory, options: type | str | None = None, runtime: tuple[str, ...] = ()) -> None:
    """Add (or replace) a localiser: ``factory(config=options, **runtime)`` returns a
    :class:`~horyon.core.contracts.Localiser`."""
    LOCALISERS[name] = StageEntry(factory, options, tuple(runtime))


def register_correspondences(name: str, factory: Factory, options: type | str | None = None, runtime: tuple[str, ...] = ()) -> None:
    """Add (or replace) a describe + match stage: ``factory(config=options, **runtime)`` returns a
    :class:`~horyon.core.contracts.Correspondences`."""
    CORRESPONDENCES[name] = StageEntry(factory, options, tuple(runtime))


def resolve(factory: Factory | type | None, what: str) -> Any:
    """Import a ``"module:attr"`` reference (or return a callable / None as is)."""
    if factory is None or callable(factory):
        return factory
    module_name, _, attr = factory.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and module_name.startswith(exc.name):
            raise HoryonInputError(f"{what} is not available in this install: module {module_name} is missing") from exc
        raise
    return getattr(module, attr)


def _entry(table: dict[str, StageEntry], name: str, what: str) -> StageEntry:
    if name not in table:
        raise HoryonInputError(f"unknown {what} {name!r}; expected one of {sorted(table)}")
    return table[name]


def localiser_options_type(name: str) -> type | None:
    """The options dataclass of localiser ``name`` (None: it takes none)."""
    if name == AUTO:
        return resolve(LOCALISERS["self"].options, "crop mode 'self'")
    return resolve(_entry(LOCALISERS, name, "crop mode").options, f"crop mode {name!r}")


def correspondences_options_type(name: str) -> type | None:
    """The options dataclass of correspondence method ``name``."""
    return resolve(_entry(CORRESPONDENCES, name, "method").options, f"method {name!r}")


def registration_options_type(name: str) -> type | None:
    """The options dataclass of registration method ``name`` (None for ``kabsch``), from
    :data:`horyon.registration.api.OPTIONS`."""
    from horyon.registration.api import OPTIONS

    if name not in OPTIONS:
        raise HoryonInputError(f"unknown registration method {name!r}; expected one of {sorted(OPTIONS)}")
    return OPTIONS[name]


def refine_options_type(name: str) -> type | None:
    """The options dataclass of pose refinement ``name`` (None for ``none``), from
    :data:`horyon.registration.icp.REFINE_OPTIONS`."""
    from horyon.registration.icp import REFINE_OPTIONS

    if name not in REFINE_OPTIONS:
        raise HoryonInputError(f"unknown refinement {name!r}; expected one of {sorted(REFINE_OPTIONS)}")
    return REFINE_OPTIONS[name]


def _build(entry: StageEntry, what: str, options: Any, runtime: dict[str, Any]) -> Any:
    factory = resolve(entry.factory, what)
    kwargs = {k: v for k, v in runtime.items() if k in entry.runtime}
    return factory(config=options, **kwargs) if entry.options is not None else factory(**kwargs)


def make_localiser(name: str, options: Any = None, **runtime: Any) -> Any:
    """Localiser ``name`` with its options dataclass (None: its defaults) and runtime arguments."""
    return _build(_entry(LOCALISERS, name, "crop mode"), f"crop mode {name!r}", options, runtime)


def make_correspondences(name: str, options: Any = None, **runtime: Any) -> Any:
    """Correspondence stage ``name`` with its options dataclass (None: its defaults) and runtime arguments."""
    return _build(_entry(CORRESPONDENCES, name, "method"), f"method {name!r}", options, runtime)
