"""Does a trained policy look at the scene? A ten-second check on one task's episode starts.

Every episode of a task starts from the same home pose with the same instruction; only the layout
differs, and so does the expert's first move (towards the cube: x from -1 to +1). A policy that
reads the images must change its first action with the layout. On the first frame of ``--episodes``
demonstrations of ``--task`` this prints and writes:

* ``conv_std``: per convolution of the front camera's strided branch, the standard deviation across
  layouts of its activations (mean over channels and positions). Near zero means the image encoder
  has collapsed to a constant: whatever the later layers do, they cannot see the layout;
* ``p_x_positive``: from the fully masked grid, the expert's probability that the first action's x
  token lies above the middle bin (x > 0), beside ``true_x``, the expert's own first x;
* ``sign_agreement``: the share of episodes with |true x| > 0.3 where P(x > 0) is on the right side
  of 0.5 (0.5 is what a policy blind to the layout gets on average).

``python -m tsmask_lite.experiments.layout_check --checkpoint PATH [--task T] [--data DIR] [--json OUT]``.
RESULTS.md ("Layout check: why the first policies were blind") quotes it for the old and the new
checkpoints (data/results/layout_check/).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from tsmask_lite.model import TSMaskModel
from tsmask_lite.pipeline.data import DemonstrationDataset
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.utils.atomic import write_json_atomic


def episode_starts(dataset: DemonstrationDataset, task: str, episodes: int) -> np.ndarray:
    """Window indices of the first frame of the first ``episodes`` episodes of ``task``."""
    starts = [int(np.flatnonzero(dataset.episode_of == e)[0]) for e, ep in enumerate(dataset.episodes)
              if str(ep["task"]) == task]
    if not starts:
        raise ValueError(f"no episode of task {task!r} in the dataset")
    return np.array(starts[:episodes])


@torch.no_grad()
def layout_check(policy: TSMaskPolicy, dataset: DemonstrationDataset, task: str, episodes: int = 12) -> dict:
    """The numbers described in the module docstring, for one policy and one task."""
    if not isinstance(policy.model, TSMaskModel):
        raise ValueError("layout_check reads the TS-Mask expert's logits; a baseline head has none")
    model = policy.model.eval()
    batch = dataset.batch(episode_starts(dataset, task, episodes))
    vlm = model.backbone
    images = batch["front"].float() / 255.0
    cond = vlm.instruction_vector(batch["instruction_ids"], batch["instruction_padding"])
    encoder = (vlm.image_encoder if vlm.image_encoder is not None
               else vlm.camera_encoders[vlm.config.cameras.index("front")])
    conv_std = [a.std(0).mean().item() for a in encoder.conv_activations(images, cond)]
    n = len(images)
    tokens = torch.full((n, model.T, model.D), model.mask_id)
    probs = model.logits(batch, tokens).softmax(-1)[:, 0, 0]
    p_pos = probs[:, model.num_bins // 2:].sum(-1)
    true_x = batch["actions"][:, 0, 0]
    clear = true_x.abs() > 0.3
    agree = ((p_pos > 0.5) == (true_x > 0))[clear].float().mean().item() if clear.any() else float("nan")
    return {"task": task, "episodes": n, "conv_std": conv_std, "p_x_positive": p_pos.tolist(),
            "true_x": true_x.tolist(), "sign_agreement": agree}


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(prog="python -m tsmask_lite.experiments.layout_check", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="a policy.safetensors")
    parser.add_argument("--task", default="object/red_cube_in_bin")
    parser.add_argument("--data", default="data/cache/demos")
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--json", help="write the result here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    policy, _ = TSMaskPolicy.load(args.checkpoint)
    result = {"checkpoint": args.checkpoint,
              **layout_check(policy, DemonstrationDataset(args.data, T=policy.T), args.task, args.episodes)}
    print(f"{args.checkpoint} on {args.task} ({result['episodes']} episode starts)")
    print("  activation std across layouts, per convolution:", " ".join(f"{v:.2g}" for v in result["conv_std"]))
    print("  true first x:", " ".join(f"{v:+.1f}" for v in result["true_x"]))
    print("  P(x > 0):    ", " ".join(f"{v:.2f}" for v in result["p_x_positive"]))
    print(f"  right side of 0.5 where |x| > 0.3: {result['sign_agreement']:.2f}")
    if args.json:
        write_json_atomic(args.json, result)


if __name__ == "__main__":
    main()
