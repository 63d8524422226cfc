"""Text prompts per object: ``prompts.json`` maps obj_id → {name, standard, generic, no_name, misleading}.

The four variants are the paper's prompt ablation: standard ("brown open laptop"),
generic ("laptop"), no_name ("brown open object"), misleading ("white closed laptop").
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from horyon.errors import HoryonInputError

PROMPT_TYPES = ("standard", "generic", "no_name", "misleading")
PROMPT_FIELDS = ("name", *PROMPT_TYPES)


@dataclass(frozen=True)
class Prompts:
    """A prompt table: ``table[obj_id][variant]``; ``source`` names the file for error messages."""

    table: dict[int, dict[str, str]]
    source: str = "prompts"

    @classmethod
    def from_file(cls, path: str | Path) -> "Prompts":
        """Read a prompts.json; every entry must be an object of strings."""
        path = Path(path)
        if not path.is_file():
            raise HoryonInputError(
                f"prompts file not found: {path} (expected JSON obj_id → {{{', '.join(PROMPT_FIELDS)}}}; "
                "pass --prompts FILE to use another)"
            )
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError as exc:
            raise HoryonInputError(f"prompts file {path} is not UTF-8 text: {exc}") from exc
        except json.JSONDecodeError as exc:
            raise HoryonInputError(f"prompts file {path} is not valid JSON: {exc}") from exc
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data: dict, source: str = "prompts") -> "Prompts":
        if not isinstance(data, dict):
            raise HoryonInputError(f"{source}: expected a JSON object obj_id → prompts, got {type(data).__name__}")
        table: dict[int, dict[str, str]] = {}
        for key, entry in data.items():
            try:
                obj_id = int(key)
            except ValueError:
                raise HoryonInputError(f"{source}: keys must be integer object ids, got {key!r}") from None
            if not isinstance(entry, dict) or not all(isinstance(v, str) for v in entry.values()):
                raise HoryonInputError(f"{source}: object {obj_id}: expected an object of strings, got {entry!r}")
            table[obj_id] = dict(entry)
        return cls(table, source)

    def prompt_for(self, obj_id: int, prompt_type: str = "standard") -> str:
        """The ``prompt_type`` prompt of object ``obj_id``; a clear error when either is missing."""
        if prompt_type not in PROMPT_FIELDS:
            raise HoryonInputError(f"unknown prompt type {prompt_type!r}; expected one of {list(PROMPT_TYPES)}")
        entry = self.table.get(int(obj_id))
        if entry is None:
            raise HoryonInputError(f"{self.source}: no prompts for object {obj_id} (have {sorted(self.table)})")
        text = entry.get(prompt_type, "").strip()
        if not text:
            raise HoryonInputError(f"{self.source}: object {obj_id} has no {prompt_type!r} prompt")
        return text

    def check(self, obj_ids: list[int], prompt_type: str) -> None:
        """Raise before a long run if any of ``obj_ids`` lacks the ``prompt_type`` prompt."""
        for obj_id in sorted(set(obj_ids)):
            self.prompt_for(obj_id, prompt_type)


def load_prompts(path: str | Path) -> Prompts:
    """Read a prompts.json file (see :class:`Prompts`)."""
    return Prompts.from_file(path)


def shipped_prompts(name: str) -> dict | None:
    """The prompt table shipped for dataset ``name`` (``horyon/data/prompt_tables/<name>.json``; keys as in
    the file: obj_id strings, or model names), or None when none ships."""
    path = Path(__file__).resolve().parent / "prompt_tables" / f"{name}.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None
