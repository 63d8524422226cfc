"""demo, estimate and evaluate share one default method (issue 8: the best offline method on lmo-s2)."""

from horyon.cli import build_parser
from horyon.pipeline import available_methods
from horyon.pipeline.registry import DEFAULT_METHOD


def test_default_method_is_a_registered_pipeline_method():
    assert DEFAULT_METHOD in available_methods()


def test_demo_and_estimate_default_to_the_shared_method():
    parser = build_parser()
    assert parser.parse_args(["demo"]).method == DEFAULT_METHOD
    args = parser.parse_args(["estimate", "--anchor-rgb", "a.png", "--anchor-depth", "a.png", "--query-rgb", "q.png",
                              "--query-depth", "q.png", "--intrinsics", "k.json", "--prompt", "a mug"])
    assert args.method == DEFAULT_METHOD


def test_evaluate_defaults_to_the_shared_method_unless_poses_are_given(monkeypatch, tmp_path):
    import horyon.evaluate.runner as runner

    seen = []

    def capture(opts):
        seen.append(opts)
        raise SystemExit(0)

    monkeypatch.setattr(runner, "run_evaluation", capture)
    parser = build_parser()
    base = ["evaluate", "--dataset", str(tmp_path), "--pairs", str(tmp_path / "p.csv"), "--out", str(tmp_path / "o")]
    for extra, method, poses in (([], DEFAULT_METHOD, None), (["--poses", "pred.csv"], None, "pred.csv"),
                                 (["--method", "sift"], "sift", None)):
        args = parser.parse_args(base + extra)
        try:
            args.func(args)
        except SystemExit:
            pass
        assert seen[-1].method == method
        assert (seen[-1].poses is None) == (poses is None)
