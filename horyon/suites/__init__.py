"""The paper's benchmark suite: dataset names, their settings, readers and shipped prompts.

``SUITES[name]`` describes one test set of the paper's Table II (plus ``lmo``). Prompt files
(``horyon/suites/prompts/<name>.json``) use the ``prompts.json`` format (obj_id →
``{"name", "generic", ...}``) plus ``"verified"``: descriptive variants (standard / no_name /
misleading) exist only where someone looked at the images; everything else has a name and a
generic prompt from the official object list. Users override any of it with ``--prompts FILE``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from horyon.data.base import PoseDataset
from horyon.data.prompts import shipped_prompts
from horyon.errors import HoryonInputError


@dataclass(frozen=True)
class SuiteDataset:
    """One benchmark dataset: where to find it under a root, how to read it, how to score it."""

    name: str
    title: str  # the paper's column name
    folders: tuple[str, ...]  # folder names tried under --root, in order
    kind: str  # "bop" or "real275"
    split: str
    vsd_delta_mm: float = 15.0
    image_width: int = 640  # MSPD thresholds scale by width / 640
    prompts_source: str = ""

    def find(self, root: str | Path) -> Path | None:
        for name in self.folders:
            cand = Path(root) / name
            if cand.is_dir():
                return cand
        return None

    def open(self, folder: str | Path) -> PoseDataset:
        """Open the dataset folder; a folder in the wrong layout raises an error saying what was expected."""
        folder = Path(folder)
        if self.kind == "real275":
            from horyon.data.nocs import Real275Dataset

            return Real275Dataset(folder)
        from horyon.data.bop import BopDataset

        if not (folder / self.split).is_dir():
            raise HoryonInputError(
                f"{self.name}: expected a BOP dataset at {folder} with a '{self.split}/' split folder "
                f"(scene folders with rgb/, depth/, mask_visib/, scene_gt.json, scene_camera.json) and "
                f"models/ or models_eval/ with models_info.json"
            )
        return BopDataset(folder, split=self.split)


SUITES: dict[str, SuiteDataset] = {
    s.name: s
    for s in (
        SuiteDataset(
            "real275", "REAL275", ("real275", "REAL275", "nocs", "NOCS"), "real275", "real_test",
            prompts_source="NOCS model names; generic prompts are the NOCS categories; no verified descriptions.",
        ),
        SuiteDataset(
            "tyol", "Toyota-Light", ("tyol", "TYO-L", "toyl"), "bop", "test",
            prompts_source="none shipped: the BOP TYO-L release names no objects; pass --prompts FILE.",
        ),
        SuiteDataset(
            "lm", "Linemod", ("lm", "LM", "linemod"), "bop", "test",
            prompts_source="official Linemod names; objects shared with LM-O carry the verified lmo descriptions.",
        ),
        SuiteDataset(
            "lmo", "Linemod-Occluded", ("lmo", "LM-O", "lmo-s2"), "bop", "test",
            prompts_source="written by hand from the lmo-s2 frames (verified).",
        ),
        SuiteDataset(
            "ycbv", "YCB-Video", ("ycbv", "YCB-V", "ycb-video"), "bop", "test",
            prompts_source="official YCB-Video names (BOP obj_id 1-21); no verified descriptions.",
        ),
    )
}

PAPER_DATASETS = ("real275", "tyol", "lm", "ycbv")


def get_suite(name: str) -> SuiteDataset:
    if name not in SUITES:
        raise HoryonInputError(f"unknown benchmark dataset {name!r}; known: {', '.join(SUITES)}")
    return SUITES[name]


def load_suite_prompts(name: str) -> dict:
    """The shipped prompts of a suite dataset (:func:`horyon.data.prompts.shipped_prompts`), or an error
    saying where its prompts come from."""
    table = shipped_prompts(name)
    if table is None:
        raise HoryonInputError(f"no prompts ship for {name}: {get_suite(name).prompts_source}")
    return table
