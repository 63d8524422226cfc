"""``horyon synth``: generate a synthetic BOP-format RGB-D dataset with descriptive prompts."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "synth",
        help="generate synthetic BOP-format RGB-D training scenes with prompts and a pair list",
        description="Render procedural (and packaged) objects on textured tables with random cameras and "
        "lights into a BOP dataset: rgb, depth (uint16 mm), mask, mask_visib, scene_gt(_info), scene_camera, "
        "models + models_info.json, prompts.json (colour words computed from rendered pixels), pairs.csv, "
        "README.md with the sources and licences. Rerun the same command to resume.",
    )
    p.add_argument("--out", required=True, help="output folder (created; resumed when rerun with the same arguments)")
    p.add_argument("--scenes", type=int, default=10, help="number of scenes (default 10)")
    p.add_argument("--views-per-scene", type=int, default=10, help="camera views per scene (default 10)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--objects", nargs="+", default=["procedural"], metavar="SOURCE",
                   help="object sources: procedural (default), pybullet (needs the optional pybullet package), "
                   "or folders of PLY/OBJ meshes")
    p.add_argument("--num-objects", type=int, help="number of distinct objects (default: about scenes × targets / 3)")
    p.add_argument("--targets-per-scene", type=int, default=3, help="annotated objects per scene (default 3)")
    p.add_argument("--width", type=int, default=640, help="image width in px (default 640)")
    p.add_argument("--height", type=int, default=480, help="image height in px (default 480)")
    p.add_argument("--distractors", type=int, nargs=2, default=[1, 4], metavar=("MIN", "MAX"),
                   help="unannotated distractors per scene, drawn in [MIN, MAX] (default 1 4)")
    p.add_argument("--confusers", type=float, default=0.0, metavar="P",
                   help="share of distractors drawn from a target's category, so that only the prompt's colour, "
                        "pattern or material tells them apart (default 0)")
    p.add_argument("--shades", type=float, default=0.0, metavar="P",
                   help="probability that each object colour is a dark, light or washed-out shade of its palette "
                        "colour; prompts then say \"dark green\", \"light blue\", \"off-white\" (default 0)")
    p.add_argument("--depth-noise", action="store_true", help="apply the sensor-like depth noise model")
    p.add_argument("--no-shadows", action="store_true", help="skip shadow rays (faster, flatter images)")
    p.add_argument("--split", default="train", help="split folder name (default train)")
    p.add_argument("--pairs", type=int, default=2000, help="at most this many cross-scene pairs (default 2000)")
    p.add_argument("--workers", type=int, default=1, help="render scenes in this many processes (default 1)")
    p.add_argument("--overwrite", action="store_true", help="regenerate a folder this command wrote before")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def config_from_args(args: argparse.Namespace):
    from horyon.synth.dataset import SynthConfig
    from horyon.synth.scene import SceneConfig
    from horyon.synth.sources import parse_sources

    scene = SceneConfig(width=args.width, height=args.height, depth_noise=args.depth_noise, shadows=not args.no_shadows,
                        distractors=(int(args.distractors[0]), int(args.distractors[1])), confusers=float(args.confusers),
                        shades=float(args.shades))
    return SynthConfig(
        scenes=args.scenes, views_per_scene=args.views_per_scene, seed=args.seed,
        objects=tuple(parse_sources(args.objects)), num_objects=args.num_objects,
        targets_per_scene=args.targets_per_scene, split=args.split, pairs=args.pairs, scene=scene,
    )


def run(args: argparse.Namespace) -> int:
    from horyon.synth.dataset import generate

    cfg = config_from_args(args)
    command = "horyon " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["synth"] else "horyon synth"
    report = generate(Path(args.out), cfg, overwrite=args.overwrite, progress=not args.no_progress, command=command,
                      workers=max(1, args.workers))
    fps = report.views / report.seconds if report.seconds > 0 else float("nan")
    print(f"wrote {report.out}: {report.scenes_rendered} scenes rendered, {report.scenes_skipped} already done, "
          f"{report.views} views in {report.seconds:.1f} s ({fps:.2f} views/s), {report.pairs} pairs in pairs.csv")
    return 0
