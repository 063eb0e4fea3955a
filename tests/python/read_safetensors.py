"""Reads a model's safetensors file with the `safetensors` package, independently of mbrl and
libtorch, and prints {name: {"dtype", "shape", "sha256"}} as JSON: the hash over each
tensor's own bytes, so that a test can compare one tensor of two files (a model's parameters
without its batch-norm statistics, say).
"""
import hashlib
import json
import sys

import numpy as np
from safetensors.numpy import load_file


def main(path: str) -> None:
    out = {}
    for name, array in load_file(path).items():
        out[name] = {
            "dtype": str(array.dtype),
            "shape": list(array.shape),
            "sha256": hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest(),
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
