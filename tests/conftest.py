"""Shared fixtures. Tests that need ../shared/data skip cleanly when it is absent."""

from __future__ import annotations

import importlib.util
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HORYON_SHARED", REPO.parent / "shared"))
LMO_S2 = SHARED / "data" / "lmo-s2"
METRIC_VECTORS = SHARED / "data" / "lmo-s2-metric-vectors"


@pytest.fixture(scope="session")
def load_benchmark():
    """``load_benchmark("ar_by_angle")``: the script ``benchmarks/ar_by_angle.py`` as a module."""

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture(scope="session")
def lmo_s2_root() -> Path:
    if not (LMO_S2 / "test").is_dir():
        pytest.skip(f"needs {LMO_S2} (../shared/data/lmo-s2)")
    return LMO_S2


@pytest.fixture(scope="session")
def metric_vectors_root() -> Path:
    if not (METRIC_VECTORS / "reference.json").is_file():
        pytest.skip(f"needs {METRIC_VECTORS}")
    return METRIC_VECTORS


@dataclass
class DemoPair:
    """The first shipped demo pair: its two frames, the object's two masks, the true T_A→Q (metres) and
    the object's standard prompt."""

    frames: tuple
    masks: tuple[np.ndarray, np.ndarray]
    T_a2q_m: np.ndarray
    prompt: str


@pytest.fixture
def demo_pair() -> DemoPair:
    from horyon.cli.demo import DEMO_SPLIT, demo_data_dir
    from horyon.data.bop import BopDataset
    from horyon.data.pairs import read_pairs

    root = demo_data_dir()
    ds = BopDataset(root, split=DEMO_SPLIT, models="models")
    p = read_pairs(root / "pairs.csv")[0]
    T = ds.instance(p.scene_q, p.im_q, p.inst_q).T_m2c_mm @ np.linalg.inv(ds.instance(p.scene_a, p.im_a, p.inst_a).T_m2c_mm)
    T[:3, 3] /= 1000.0
    return DemoPair(
        frames=(ds.frame(p.scene_a, p.im_a), ds.frame(p.scene_q, p.im_q)),
        masks=(ds.mask(p.scene_a, p.im_a, p.inst_a), ds.mask(p.scene_q, p.im_q, p.inst_q)),
        T_a2q_m=T,
        prompt=ds.prompt_table.prompt_for(int(p.obj_id), "standard"),
    )


@pytest.fixture
def fake_refinement(monkeypatch):
    """``fake_refinement(fn)``: the pipeline refines every start by ``fn(clouds, T_a2q_m, max_distance_m)``,
    one start at a time or side by side (``refine_all_on_clouds``), instead of ICP."""
    from horyon.registration import icp

    def use(fn) -> None:
        monkeypatch.setattr(icp, "refine_on_clouds", fn)
        monkeypatch.setattr(icp, "refine_all_on_clouds", lambda clouds, starts, d, workers=1: [fn(clouds, T, d) for T in starts])

    return use
