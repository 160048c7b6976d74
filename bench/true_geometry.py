"""Is the objective or the optimisation to blame? The loss at the true geometry of synthetic scenes.

On scenes of ``vis-annotate synth --preset driving`` (true depth in ``gt/depth``, camera poses in
``gt/poses``), the training objective of ``insta-dm train --no-instances`` is evaluated on
held-out snippets with the true depth and the true ego-motion put in place of the networks', with
the translation scaled by a factor (1: the truth; below 1: the small-parallax family the trained
runs fall into), at full resolution and on image pyramids (1/2, 1/4). Then, for each checkpoint
given, the same snippets with the trained networks: their loss, their mean translation per frame and
its ratio to their median depth, beside the truth's. If the truth's loss is far below the trained
nets' the objective is right and the optimisation did not find it.

    python bench/true_geometry.py --scenes bench/_ablation/test/synth
    python bench/true_geometry.py --scenes bench/_ablation/test/synth --checkpoints RUN/checkpoints/step_00000400.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from insta_dm.evaluate import load_depth_map  # noqa: E402
from insta_dm.geometry import invert_pose, mat_to_pose_vec  # noqa: E402
from insta_dm.model import InstaDM, ObjectiveConfig  # noqa: E402
from insta_dm.models import build_depth_net, build_pose_net  # noqa: E402
from insta_dm.odometry import read_poses  # noqa: E402
from insta_dm.predict import Predictor  # noqa: E402

#: The four directed views of a snippet as :func:`insta_dm.model._views` orders them: (source,
#: destination) frame indices, 0 the target, 1 and 2 its previous and next frames.
VIEWS = ((1, 0), (0, 1), (2, 0), (0, 2))
FAR = 100.0  # metres given to pixels without true depth (the sky)


class _Given(torch.nn.Module):
    """A stand-in network: a Pose-Net that returns given 6-vectors, or a DepthNet that returns given
    depth, whatever it is shown."""

    def __init__(self, value: torch.Tensor) -> None:
        super().__init__()
        self.value = value

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        return self.value

    def depth(self, image: torch.Tensor) -> torch.Tensor:
        return self.value


def snippets(scenes: Path, every: int) -> list[dict]:
    """Snippets of a ``vis-annotate synth`` folder: images ``[3, 3, H, W]`` (target, previous, next),
    true depth ``[3, 1, H, W]`` in metres, ``K [3, 3]`` and the true ``T_d_s [4, 4, 4]`` of the four
    views, a target every ``every`` frames."""
    out = []
    for seq in sorted(p for p in (scenes / "input").iterdir() if p.is_dir()):
        frames = sorted(seq.glob("*.png"))
        poses = torch.from_numpy(read_poses(scenes / "gt" / "poses" / f"{seq.name}.txt")).float()
        K = torch.from_numpy(np.loadtxt(seq / "cam.txt")).float()
        for t in range(1, len(frames) - 1, every):
            index = (t, t - 1, t + 1)
            images = [cv2.cvtColor(cv2.imread(str(frames[i])), cv2.COLOR_BGR2RGB) for i in index]
            depth = [load_depth_map(scenes / "gt" / "depth" / seq.name / f"{frames[i].stem}.npy") for i in index]
            depth = np.nan_to_num(np.stack(depth), nan=FAR, posinf=FAR)
            depth = np.where(depth > 0, depth, FAR).clip(0.5, FAR)
            T_d_s = torch.stack([invert_pose(poses[index[d]][None])[0] @ poses[index[s]] for s, d in VIEWS])
            out.append({
                "images": torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255,
                "depth": torch.from_numpy(depth).float()[:, None],
                "K": K,
                "T_d_s": T_d_s,
                "rgb": images,
            })  # fmt: skip
    return out


def _batch(s: dict, factor: int) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """The snippet at ``1 / factor`` of its resolution (area-averaged): the model's batch, depth, K."""
    images, depth, K = s["images"], s["depth"], s["K"].clone()
    if factor > 1:
        images, depth = F.avg_pool2d(images, factor), F.avg_pool2d(depth, factor)
        K[:2, :2] /= factor
        K[:2, 2] = (K[:2, 2] + 0.5) / factor - 0.5
    H, W = images.shape[-2:]
    none = torch.zeros(1, 2, 0, H, W)
    batch = {"tgt": images[:1], "refs": images[1:][None], "K": K[None], "tgt_masks": none, "ref_masks": none.clone()}
    return batch, depth, K


def _loss(model: InstaDM, batch: dict) -> tuple[float, float]:
    with torch.no_grad():
        out = model(batch)
    return float(out.terms["photometric"]), float(out.terms["valid_fraction"])


def true_geometry_losses(held_out: list[dict], scales: list[float], factors: list[int]) -> dict:
    """``L_p`` (and the counted fraction) at the true depth and ego-motion, translation times each scale."""
    model = InstaDM(build_depth_net(), build_pose_net(), build_pose_net(), ObjectiveConfig(instances=False))
    table = {}
    for factor in factors:
        for scale in scales:
            rows = []
            for s in held_out:
                batch, depth, _ = _batch(s, factor)
                model.depth_net = _Given(depth)
                T = s["T_d_s"].clone()
                T[:, :3, 3] *= scale
                model.ego_pose_net = _Given(mat_to_pose_vec(T))
                rows.append(_loss(model, batch))
            table[factor, scale] = np.mean(rows, 0)
    return table


def trained_losses(held_out: list[dict], checkpoint: Path) -> dict[str, float]:
    """The trained networks on the same snippets: ``L_p``, translation per frame, its ratio to median depth."""
    predictor = Predictor(checkpoint, device="cpu")
    model = predictor.model
    model.config = ObjectiveConfig(**{**vars(model.config), "instances": False})
    losses, ratios, translations = [], [], []
    for s in held_out:
        batch, _, _ = _batch(s, 1)
        losses.append(_loss(model, batch)[0])
        t = np.linalg.norm(predictor.ego_motion(s["rgb"][1], s["rgb"][0])[:3, 3])
        depth = predictor.depth(s["rgb"][0])
        translations.append(t)
        ratios.append(t / np.median(depth))
    return {"L_p": float(np.mean(losses)), "t": float(np.mean(translations)), "t_over_depth": float(np.mean(ratios))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--scenes", type=Path, required=True, help="a vis-annotate synth folder of driving scenes"
    )
    parser.add_argument("--every", type=int, default=7, help="a snippet every N frames")
    parser.add_argument("--scales", default="1,0.5,0.2,0.1,0", help="factors of the true translation")
    parser.add_argument("--factors", default="1,2,4", help="image pyramid levels (1/N of the resolution)")
    parser.add_argument("--checkpoints", type=Path, nargs="*", default=[], help="trained runs to compare")
    args = parser.parse_args()
    torch.set_num_threads(1)
    held_out = snippets(args.scenes, args.every)
    scales = [float(x) for x in args.scales.split(",")]
    factors = [int(x) for x in args.factors.split(",")]
    table = true_geometry_losses(held_out, scales, factors)
    true_ratio = np.mean([
        float(s["T_d_s"][0, :3, 3].norm()) / float(s["depth"][0][s["depth"][0] < FAR].median()) for s in held_out
    ])  # fmt: skip
    print(f"{len(held_out)} held-out snippets of {args.scenes}; the objective of --no-instances with its defaults\n")
    print("| geometry | resolution | L_p | pixels counted |\n|---|---|---|---|")
    for (factor, scale), (lp, valid) in table.items():
        print(f"| true depth, translation x {scale:g} | 1/{factor} | {lp:.4f} | {valid:.3f} |")
    print(f"\ntrue translation / median depth: {true_ratio:.4f}\n")
    if args.checkpoints:
        print("| checkpoint | L_p | translation a frame | translation / median depth |\n|---|---|---|---|")
        for checkpoint in args.checkpoints:
            r = trained_losses(held_out, checkpoint)
            print(f"| {checkpoint} | {r['L_p']:.4f} | {r['t']:.4f} | {r['t_over_depth']:.4f} |")


if __name__ == "__main__":
    main()
