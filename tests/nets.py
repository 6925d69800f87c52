"""Helpers for tests of cardbot's small networks."""

from __future__ import annotations

import torch


def randomise_batchnorm(model: torch.nn.Module, mean: float = 0.2) -> torch.nn.Module:
    """Give every BatchNorm of model statistics and an affine part that are not the identity (so
    that folding them into the convolutions is really tested); returns model in eval mode."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-mean, mean)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    return model.eval()


def dev_frame(seed: int, layout: str):
    """(image, the cards at least half visible and not cut, image -> table homography) of a
    development scene (seeds 900000..: never trained on) under its random camera."""
    import numpy as np

    from cardbot.sim.tabletop import random_camera, random_scene, render

    cam = random_camera(seed)
    r = render(random_scene(seed, layout=layout, camera=cam), cam, seed)
    return r.image_bgr, [t for t in r.cards if t.visible_fraction >= 0.5 and not t.cut], \
        np.linalg.inv(cam.homography_table_to_image())
