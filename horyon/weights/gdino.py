"""Load GroundingDINO (detector + processor) from a local folder or a hub id, once per process.

The ``gdino`` encoder family and the ``gdino`` localiser share one loaded model when they name
the same source (:func:`load_grounding_dino` caches by the resolved source). Weights that
cannot be reached (no such folder, no network, ``HF_HUB_OFFLINE=1``) give a short
:class:`~horyon.errors.HoryonInputError` that says how to provide a local folder, never the
hub client's stack trace.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from horyon.errors import HoryonInputError

DEFAULT_GDINO = "IDEA-Research/grounding-dino-tiny"

WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin", "pytorch_model.bin.index.json")
_TRUE = {"1", "true", "yes", "on"}
_CACHE: dict[str, "GroundingDino"] = {}


@dataclass
class GroundingDino:
    """A loaded GroundingDINO: the detector (its ``.model`` is the shared ``GroundingDinoModel``)
    and its processor (image resizing + the BERT tokenizer). ``source`` is the folder or hub id."""

    detector: Any  # transformers.GroundingDinoForObjectDetection, eval mode, frozen
    processor: Any  # transformers.GroundingDinoProcessor
    source: str


def how_to_get_weights(source: str = DEFAULT_GDINO) -> str:
    """The instruction every 'weights not reachable' message ends with."""
    repo = source if _looks_like_hub_id(source) else DEFAULT_GDINO
    name = repo.rsplit("/", 1)[-1]
    return (
        f"To provide it: on a machine with internet run `huggingface-cli download {repo} --local-dir {name}`, "
        f"copy the folder here, then pass its path (--detector /path/to/{name}, or gdino_name_or_path "
        "in the model config)"
    )


def is_offline() -> bool:
    """True when the user asked the hub client not to use the network."""
    if any(os.environ.get(v, "").strip().lower() in _TRUE for v in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")):
        return True
    try:
        from huggingface_hub import constants

        return bool(constants.HF_HUB_OFFLINE)
    except ImportError:
        return False


def _looks_like_hub_id(source: str) -> bool:
    """``owner/name`` (or a bare ``name``), not a filesystem path."""
    if source.startswith(("/", ".", "~")) or "\\" in source or source.count("/") > 1:
        return False
    return all(part and not part.startswith(".") for part in source.split("/"))


def _hub_errors() -> tuple[type[BaseException], ...]:
    """Exceptions the hub client raises for unreachable or missing weights (OSError covers most)."""
    errors: list[type[BaseException]] = [OSError]
    try:
        from huggingface_hub.errors import HfHubHTTPError, HFValidationError

        errors += [HfHubHTTPError, HFValidationError]
    except ImportError:
        pass
    for module, name in (("httpx", "HTTPError"), ("requests", "RequestException")):
        try:
            errors.append(getattr(__import__(module), name))
        except (ImportError, AttributeError):
            pass
    return tuple(errors)


def _from_pretrained(source: str, local_files_only: bool) -> GroundingDino:
    from transformers import AutoProcessor, GroundingDinoForObjectDetection

    # transformers logs its own tracebacks-in-words for failed lookups; ours is the message.
    hub_logger = logging.getLogger("huggingface_hub")
    level = hub_logger.level
    hub_logger.setLevel(logging.ERROR)
    try:
        detector = GroundingDinoForObjectDetection.from_pretrained(source, local_files_only=local_files_only)
        processor = AutoProcessor.from_pretrained(source, local_files_only=local_files_only)
    finally:
        hub_logger.setLevel(level)
    detector.requires_grad_(False)
    detector.eval()
    return GroundingDino(detector=detector, processor=processor, source=source)


def resolve_source(name_or_path: str | Path) -> str:
    """The cache key of a source: an absolute folder path, or the hub id as given.

    Raises :class:`HoryonInputError` for a path that is not a GroundingDINO folder.
    """
    text = str(name_or_path).strip()
    if not text:
        raise HoryonInputError(f"GroundingDINO source is empty; expected a local folder or a hub id. {how_to_get_weights()}")
    path = Path(text).expanduser()
    if path.exists():
        if not path.is_dir():
            raise HoryonInputError(
                f"GroundingDINO source {text!r} is a file; expected the folder written by "
                f"`save_pretrained` / `huggingface-cli download` (config.json, weights, tokenizer). {how_to_get_weights()}"
            )
        if not (path / "config.json").is_file():
            raise HoryonInputError(
                f"GroundingDINO folder {path} has no config.json; expected a folder written by "
                f"`save_pretrained` / `huggingface-cli download`. {how_to_get_weights()}"
            )
        if not any((path / name).is_file() for name in WEIGHT_FILES):
            raise HoryonInputError(
                f"GroundingDINO folder {path} has no weights (expected one of {', '.join(WEIGHT_FILES)}). "
                f"{how_to_get_weights()}"
            )
        return str(path.resolve())
    if not _looks_like_hub_id(text):
        raise HoryonInputError(f"GroundingDINO folder not found: {text}. {how_to_get_weights()}")
    return text


def load_grounding_dino(name_or_path: str | Path = DEFAULT_GDINO) -> GroundingDino:
    """Load (once per process) GroundingDINO from a local folder or a hub id.

    A hub id is first looked up in the local hub cache; the network is tried only when the hub
    client is not in offline mode. Every failure to reach the weights is a short
    :class:`HoryonInputError` naming the source and how to provide a local folder.
    """
    source = resolve_source(name_or_path)
    if source in _CACHE:
        return _CACHE[source]
    is_folder = Path(source).is_dir()
    errors = _hub_errors()
    try:
        loaded = _from_pretrained(source, local_files_only=True)
    except errors as exc:
        if is_folder:
            raise HoryonInputError(
                f"could not load GroundingDINO from folder {source}: {_first_line(exc)}. "
                f"The folder needs config.json, the weights and the processor/tokenizer files. {how_to_get_weights()}"
            ) from None
        if is_offline():
            raise HoryonInputError(
                f"GroundingDINO {source!r} is not in the local hub cache and the hub is offline "
                f"(HF_HUB_OFFLINE). {how_to_get_weights(source)}"
            ) from None
        try:
            loaded = _from_pretrained(source, local_files_only=False)
        except errors as exc2:
            raise HoryonInputError(
                f"could not get GroundingDINO {source!r} from the hub ({_first_line(exc2)}). {how_to_get_weights(source)}"
            ) from None
    _CACHE[source] = loaded
    return loaded


def clear_cache() -> None:
    """Forget loaded models (tests; freeing memory)."""
    _CACHE.clear()


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    line = (text[0] if text else type(exc).__name__).rstrip(" .")
    return line if len(line) <= 200 else line[:197] + "..."
