"""The shipped default method keeps its accuracy on fixed pairs: the run fails when AR drops below a floor.

Floors are the measured scores less a margin (registration is seeded, so reruns are identical;
the margin absorbs small numeric differences between machines):

* the demo sample's 2 pairs (synthetic, shipped, never skips): AR 88.3, ADD(S) 100 → floor 70 / 100
  (86.2 with one ICP stage, ``refine.stages=1``; 88.3 with both stages on all the points,
  ``refine.coarse_factor=1``);
* 40 fixed lmo-s2 pairs (``tests/data/lmo_s2_regression_pairs.csv``, the first 40 of the table's
  500): AR 84.5 (XFeat† 73.1 through the same pipeline, measured before the coarse first ICP stage;
  56.3 without the ICP refinement) → floor 68.
  Before the added XFeat† matches and the refinement the default scored 63.1 here; with one
  registration hypothesis instead of three, 73.8; with the refined poses compared by ICP fitness
  alone (``refine.free_space=false``), 74.2; with only the XFeat† registration's runner-ups and no
  match support (``refine.runner_ups=minority``, ``refine.match_support=0``), 78.2; without the
  dense mutual nearest neighbours registered alone (``refine.mutual_subsets=false``), 79.3; with one
  ICP stage instead of two (``refine.stages=1``), 79.7; with both stages on all the points and every
  last stage run (``refine.coarse_factor=1``, ``refine.reuse_last_stage_m=0``), 81.8.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from horyon.cli.demo import DEMO_SPLIT, demo_data_dir
from horyon.evaluate.runner import EvalOptions, run_evaluation
from horyon.pipeline.registry import DEFAULT_METHOD

LMO_PAIRS = Path(__file__).parent / "data" / "lmo_s2_regression_pairs.csv"


def test_default_method_on_the_demo_pairs(tmp_path: Path) -> None:
    root = demo_data_dir()
    result = run_evaluation(EvalOptions(
        dataset=root, pairs=root / "pairs.csv", out=tmp_path / "run", method=DEFAULT_METHOD, split=DEMO_SPLIT,
        models="models", progress=False,
    ))
    assert result["n_failed"] == 0
    assert result["AR"] >= 70.0, f"demo pairs AR {result['AR']:.1f} < floor 70 (was 88.3)"
    assert result["ADD"] == 100.0


@pytest.mark.slow
def test_default_method_on_fixed_lmo_pairs(tmp_path: Path, lmo_s2_root: Path) -> None:
    result = run_evaluation(EvalOptions(
        dataset=lmo_s2_root, pairs=LMO_PAIRS, out=tmp_path / "run", method=DEFAULT_METHOD, progress=False,
    ))
    assert result["n_pairs"] == 40
    assert result["AR"] >= 68.0, f"lmo-s2 regression pairs AR {result['AR']:.1f} < floor 68 (was 84.5)"
