# The closing set with its network inputs at half the resolution (each 2 x 2
# block of coverage averaged, then repeated 2 x 2: a 32 x 32 picture in the
# 64 x 64 the networks read), targets, labels and the rest unchanged.
# RESULTS.md "Session 18". Needs `pip install numpy safetensors`.
#   python3 experiments/closing-half-resolution.py data/closing data/closing-half
import sys, glob, os, shutil
import numpy as np
from safetensors.numpy import load_file, save_file
from safetensors import safe_open
src, dst = sys.argv[1], sys.argv[2]
os.makedirs(dst, exist_ok=True)
shutil.copy(os.path.join(src, "manifest.json"), dst)
for f in sorted(glob.glob(os.path.join(src, "*.safetensors"))):
    with safe_open(f, "np") as h:
        meta = h.metadata()
    t = load_file(f)
    for name in ("input", "input_ceiling"):
        if name in t:
            x = t[name].astype(np.float32)
            n = x.shape[0]
            m = x.reshape(n, 2, 32, 2, 32, 2).mean(axis=(3, 5))
            m = np.repeat(np.repeat(m, 2, axis=2), 2, axis=3)
            t[name] = np.rint(m).clip(0, 255).astype(np.uint8)
    save_file(t, os.path.join(dst, os.path.basename(f)), metadata=meta)
    print(f, flush=True)
