"""The baselines of Table I (paper Section V-C) and cardbot's Lang-UNet, each by name.

`MODELS[name](spec)` builds an nn.Module whose forward(Batch) returns start and end in board
units (see common.py); `TITLES[name]` is its row name in the paper's table. Sizes are kept
small so that each trains on a 2-core CPU in minutes (each module's docstring gives its shape).

Weights with the synthetic vocabulary (90 words) and, measured on the shared 2-core machine
(one thread, other jobs running), seconds per epoch of the 29,465 synthetic training examples
(batch 64): lstm 70k (29 s), lstm-cnn 414k (102 s), lstm-cnn-sa 129k (98 s), lstm-unet 124k
(250 s), rnn-noattn-noground 11k (8 s), lstm-attn-noground 158k (58 s), lang-fcnet 168k (per-object layers since 2026-12-14; its epoch time not re-measured),
lang-unet 700k (330 s timed alone; 570-740 s in the background run beside other jobs).
"""

from __future__ import annotations

from typing import Callable

import torch.nn as nn

from .cnn import LSTMCNN, LSTMCNNSA
from .common import OFFSETS, STEP_BOARD, BaselineOutput, Batch, ModelSpec, render
from .ling_unet import LingUNet
from .noground import LSTMAttnNoGround, RNNNoAttnNoGround
from .pipelined import LangFCNet, LangUNetModel
from .text_only import TextOnlyLSTM
from .trivial import Center, Random

MODELS: dict[str, Callable[[ModelSpec], nn.Module]] = {
    "center": Center,
    "random": Random,
    "lstm": TextOnlyLSTM,
    "lstm-cnn": LSTMCNN,
    "lstm-cnn-sa": LSTMCNNSA,
    "lstm-unet": LingUNet,
    "rnn-noattn-noground": RNNNoAttnNoGround,
    "lstm-attn-noground": LSTMAttnNoGround,
    "lang-fcnet": LangFCNet,
    "lang-unet": LangUNetModel,
}
TITLES = {"center": "Center", "random": "Random", "lstm": "LSTM", "lstm-cnn": "LSTM+CNN",
          "lstm-cnn-sa": "LSTM+CNN+SA", "lstm-unet": "LSTM+UNet", "rnn-noattn-noground": "RNN-NoAttn-NoGround",
          "lstm-attn-noground": "LSTM-Attn-NoGround", "lang-fcnet": "Lang-FCNet", "lang-unet": "Lang-UNet"}

__all__ = ["MODELS", "TITLES", "OFFSETS", "STEP_BOARD", "BaselineOutput", "Batch", "ModelSpec", "render"]
