"""Offline behaviour: unreachable GroundingDINO weights give a short HoryonInputError with instructions."""

from __future__ import annotations

import pytest

pytest.importorskip("transformers")

from horyon.errors import HoryonInputError  # noqa: E402
from horyon.weights import gdino as hub  # noqa: E402
from horyon.localise.config import GdinoConfig  # noqa: E402
from horyon.pipeline.registry import make_localiser  # noqa: E402

HOW = "huggingface-cli download"


def test_missing_folder(tmp_path):
    with pytest.raises(HoryonInputError, match="not found") as err:
        hub.load_grounding_dino(tmp_path / "no-such-folder")
    assert HOW in str(err.value) and "--detector" in str(err.value)


def test_folder_without_config(tmp_path):
    with pytest.raises(HoryonInputError, match="no config.json") as err:
        hub.load_grounding_dino(tmp_path)
    assert HOW in str(err.value)


def test_file_instead_of_folder(tmp_path):
    path = tmp_path / "model.safetensors"
    path.write_bytes(b"")
    with pytest.raises(HoryonInputError, match="is a file"):
        hub.load_grounding_dino(path)


def test_folder_without_weights(tmp_path):
    (tmp_path / "config.json").write_text('{"model_type": "grounding-dino"}')
    with pytest.raises(HoryonInputError, match="has no weights") as err:
        hub.load_grounding_dino(tmp_path)
    assert HOW in str(err.value) and "\n" not in str(err.value)


def test_folder_with_broken_files(tmp_path):
    (tmp_path / "config.json").write_text("{not json")
    (tmp_path / "model.safetensors").write_bytes(b"")
    with pytest.raises(HoryonInputError, match="could not load GroundingDINO from folder") as err:
        hub.load_grounding_dino(tmp_path)
    assert HOW in str(err.value) and "\n" not in str(err.value)


def test_hub_id_offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(HoryonInputError, match="offline") as err:
        hub.load_grounding_dino("horyon-tests/no-such-gdino")
    message = str(err.value)
    assert f"{HOW} horyon-tests/no-such-gdino --local-dir no-such-gdino" in message
    assert "Traceback" not in message and len(message) < 600
    assert err.value.__cause__ is None and err.value.__suppress_context__


def test_hub_unreachable(monkeypatch):
    calls = []

    def unreachable(source, local_files_only):
        calls.append(local_files_only)
        raise OSError("We couldn't connect to 'https://huggingface.co' to load the files\nlong hub text")

    monkeypatch.setattr(hub, "_from_pretrained", unreachable)
    monkeypatch.setattr(hub, "is_offline", lambda: False)
    with pytest.raises(HoryonInputError, match="could not get GroundingDINO 'IDEA-Research/grounding-dino-tiny'") as err:
        hub.load_grounding_dino("IDEA-Research/grounding-dino-tiny")
    assert calls == [True, False]  # local cache first, then the network
    assert "long hub text" not in str(err.value) and HOW in str(err.value)


def test_localiser_factory_reports_missing_weights(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(HoryonInputError, match=HOW):
        make_localiser("gdino", GdinoConfig(detector="horyon-tests/no-such-gdino"))


@pytest.mark.parametrize(
    "text, hub_id",
    [("IDEA-Research/grounding-dino-tiny", True), ("grounding-dino-tiny", True), ("./models/gdino", False),
     ("/abs/gdino", False), ("a/b/c", False), ("~/gdino", False)],
)
def test_hub_id_or_path(text, hub_id):
    assert hub._looks_like_hub_id(text) is hub_id
