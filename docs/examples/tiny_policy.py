"""A tiny policy exported the way Stable-Baselines3 and JaxMARL users export theirs: a torch module that reads
overcooked_ai's channels-last observation (N, H, W, 26) and outputs action probabilities, with no value head,
written to ONNX by torch.onnx.export. Untrained (random weights): it stands in for your trained policy.

    python docs/examples/tiny_policy.py tiny.onnx --layout cramped_room
"""

from __future__ import annotations

import argparse
import warnings

import torch

from core.sim.layouts import load_layout


class TinyPolicy(torch.nn.Module):
    def __init__(self, height: int, width: int) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(26, 8, kernel_size=3, padding=1)
        self.head = torch.nn.Linear(8 * height * width, 6)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.conv(obs.permute(0, 3, 1, 2)))  # channels-last in, as overcooked_ai encodes
        return torch.softmax(self.head(x.flatten(1)), dim=-1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="ONNX file to write")
    parser.add_argument("--layout", default="cramped_room")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    layout = load_layout(args.layout)
    torch.manual_seed(args.seed)
    policy = TinyPolicy(layout.height, layout.width).eval()
    example = torch.zeros(1, layout.height, layout.width, 26)
    with warnings.catch_warnings():  # torch 2.13 deprecates this exporter but ships it; it needs nothing else
        warnings.simplefilter("ignore")
        torch.onnx.export(policy, (example,), args.out, input_names=["obs"], output_names=["probs"],
                          dynamic_axes={"obs": {0: "batch"}, "probs": {0: "batch"}}, dynamo=False)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
