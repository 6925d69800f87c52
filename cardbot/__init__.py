"""cardbot: a natural-language tabletop robot assistant (Lang-UNet + a Dobot Magician)."""

import os

__version__ = "0.1.0"

# numpy's BLAS would start a thread per core for matrices of a few thousand numbers (cardbot's
# numpy inference); the threads cost more than they save and fight other work for the cores.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
