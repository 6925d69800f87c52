"""What the vision networks' trainers share: AdamW with a warm-up and cosine decay, and resuming
from the last epoch's checkpoint (train_finder.py, train_face.py)."""

from __future__ import annotations

import math
from pathlib import Path


def optimiser(net, lr: float, weight_decay: float, total_steps: int, warmup_steps: int):
    """(AdamW, LambdaLR): linear warm-up over warmup_steps, then cosine decay to 0 at total_steps."""
    import torch

    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    total_steps, warmup_steps = max(1, total_steps), max(1, warmup_steps)

    def factor(step: int) -> float:
        return min(1.0, (step + 1) / warmup_steps) * 0.5 * (1 + math.cos(math.pi * min(step, total_steps) / total_steps))

    return opt, torch.optim.lr_scheduler.LambdaLR(opt, factor)


def resume_from(last: Path, net, opt, sched) -> tuple[int, float, float]:
    """Load net, optimiser and schedule from a last-epoch checkpoint (weights_only); returns its
    (epochs done, best validation score, training seconds)."""
    import torch

    ck = torch.load(str(last), map_location="cpu", weights_only=True)
    net.load_state_dict(ck["state_dict"])
    opt.load_state_dict(ck["optimizer"])
    sched.load_state_dict(ck["scheduler"])
    return ck["epoch"], ck["best"], ck["seconds"]
