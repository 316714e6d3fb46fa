"""Development aid (needs OpenCV's Python module, Debian's python3-opencv; not a project
dependency): writes data/fixtures/cv_resize/, random images and what cv2.resize(img, (W, H)) with
its default INTER_LINEAR makes of them, as PNGs (16-bit grey, 8-bit colour). The published ViViD
preparation resizes with that call; tests/test_prepare.cpp checks data::resize_linear against
these files. Written with OpenCV 4.6.0 (Debian 12)."""
import os, sys
import numpy as np, cv2

out = sys.argv[1] if len(sys.argv) > 1 else 'data/fixtures/cv_resize'
os.makedirs(out, exist_ok=True)
rng = np.random.default_rng(7)
# (source w, h) -> 32 x 24: exactly half (OpenCV switches to INTER_AREA), a quarter, uneven
# factors in x and y, and a source of odd size.
for w, h in [(64, 48), (128, 96), (50, 37), (41, 29)]:
    for kind in ('u16', 'u8'):
        if kind == 'u16':
            img = rng.integers(0, 16384, size=(h, w)).astype(np.uint16)
        else:
            img = rng.integers(0, 256, size=(h, w, 3)).astype(np.uint8)
        dst = cv2.resize(img, (32, 24))
        # cv2 writes colour as BGR; the files hold RGB, as the project's images do.
        write = (lambda p, a: cv2.imwrite(p, a if a.ndim == 2 else a[:, :, ::-1]))
        write(os.path.join(out, f'{w}x{h}_{kind}.png'), img)
        write(os.path.join(out, f'{w}x{h}_{kind}_to_32x24.png'), dst)
