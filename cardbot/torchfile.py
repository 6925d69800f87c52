"""Read a file written by `torch.save` into numpy arrays, without importing torch.

Why: importing torch takes about two seconds of CPU, most of a `cardbot say` cold start, while
inference of cardbot's two small networks needs only numpy (cardbot/model/np_lang_unet.py,
cardbot/vision/np_index_net.py). The format is a zip holding `data.pkl` (a pickle whose tensors
are persistent ids naming raw little-endian storages `data/<key>` in the same zip). Like
`torch.load(weights_only=True)`, only plain containers, numbers, strings and tensors are
accepted: any other class in the pickle is refused.
"""

from __future__ import annotations

import collections
import io
import pickle
import zipfile
from pathlib import Path

import numpy as np

_DTYPES = {"FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
           "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16,
           "CharStorage": np.int8, "ByteStorage": np.uint8, "BoolStorage": np.bool_}


class TorchFileError(ValueError):
    """Not a torch.save zip, or it holds something other than plain data and tensors."""


class _Storage:
    def __init__(self, dtype) -> None:
        self.dtype = dtype


def _rebuild_tensor_v2(storage: np.ndarray, offset: int, size, stride, requires_grad=False, hooks=None,
                       metadata=None) -> np.ndarray:
    if not size:
        return storage[offset].copy()
    item = storage.itemsize
    view = np.lib.stride_tricks.as_strided(storage[offset:], shape=tuple(size), strides=tuple(s * item for s in stride))
    return np.array(view)  # a compact copy that owns its memory


_ALLOWED = {("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
            ("collections", "OrderedDict"): collections.OrderedDict}


class _Unpickler(pickle.Unpickler):
    def __init__(self, data: bytes, zf: zipfile.ZipFile, root: str) -> None:
        super().__init__(io.BytesIO(data))
        self.zf, self.root, self.storages = zf, root, {}

    def find_class(self, module: str, name: str):
        if module == "torch" and name in _DTYPES:
            return _Storage(_DTYPES[name])
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        raise TorchFileError(f"the file holds a {module}.{name}, which is not plain data")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage" and isinstance(pid[1], _Storage)):
            raise TorchFileError(f"unexpected persistent id {pid!r:.60}")
        _, kind, key, _location, numel = pid
        if key not in self.storages:
            raw = self.zf.read(f"{self.root}/data/{key}")
            arr = np.frombuffer(raw, dtype=np.dtype(kind.dtype).newbyteorder("<"))
            if arr.size < numel:
                raise TorchFileError(f"storage {key} is short ({arr.size} of {numel} values)")
            self.storages[key] = arr.astype(kind.dtype, copy=False)
        return self.storages[key]


def load(path: Path | str):
    """The object torch.save wrote, tensors as numpy arrays. TorchFileError when it cannot be read."""
    try:
        with zipfile.ZipFile(path) as zf:
            pkl = [n for n in zf.namelist() if n.endswith("/data.pkl")]
            if len(pkl) != 1:
                raise TorchFileError("no data.pkl in the archive")
            root = pkl[0][: -len("/data.pkl")]
            if zf.read(f"{root}/byteorder").strip() not in (b"little", b""):
                raise TorchFileError("big-endian tensors are not supported")
            return _Unpickler(zf.read(pkl[0]), zf, root).load()
    except (zipfile.BadZipFile, KeyError, EOFError, pickle.UnpicklingError, OSError, AttributeError) as e:
        raise TorchFileError(f"{type(e).__name__}: {e}") from None
