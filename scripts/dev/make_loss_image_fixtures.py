"""Development aid (needs Debian's python3-opencv, python3-numpy and python3-torch; not project
dependencies): writes data/fixtures/loss_image/, the reference behaviour of the successor
method's loss images (thermal::loss_images; tests/test_loss_image.cpp reads these files).

  clahe_<name>.png, clahe_<name>_c<clip>_t<tiles>.png
      8-bit images and what OpenCV's CLAHE, cv2.createCLAHE(clip, (tiles, tiles)).apply, makes of
      them: sizes that divide into the tiles and sizes that do not (OpenCV pads by reflection).
  sample_raw.npy          (3, H, W) float32 raw counts, the frames of one sample
  sample_rearranged.npy   (3, H, W) float32: the shared window and the joint 30-bin rearrangement,
                          written here in torch float32 as the published transform computes them
  sample_clahe.npy        (3, H, W) float32 of 8-bit values: that, * 255 cast to uint8, then CLAHE (clip 3, 8 x 8)

The frames are made so that each of them has values in every bin: the published loop's skip of
an empty bin (the one place where tsfm's map differs on purpose) then never happens.
Written with OpenCV 4.6.0, NumPy 1.24 and torch 1.13 (Debian 12)."""
import os, sys
import numpy as np, cv2, torch

out = sys.argv[1] if len(sys.argv) > 1 else 'data/fixtures/loss_image'
os.makedirs(out, exist_ok=True)
rng = np.random.default_rng(11)


def smooth(h, w, lo, hi):
    """A smooth random field with some texture, in [lo, hi]."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    f = np.zeros((h, w))
    for _ in range(6):
        a, b, c, d = rng.uniform(0.02, 0.25, 4)
        f += rng.uniform(0.5, 1.5) * np.sin(a * x + b * y + rng.uniform(0, 6)) * np.cos(c * x - d * y)
    f += 0.3 * rng.standard_normal((h, w))
    f = (f - f.min()) / (f.max() - f.min())
    return lo + (hi - lo) * f


# CLAHE on 8-bit images.
cases = {
    'smooth_64x48': smooth(48, 64, 0, 255).astype(np.uint8),
    'smooth_83x61': smooth(61, 83, 20, 230).astype(np.uint8),    # pads to 88 x 64
    'noise_40x30': rng.integers(0, 256, size=(30, 40)).astype(np.uint8),  # pads to 40 x 32
    'narrow_64x48': smooth(48, 64, 100, 130).astype(np.uint8),   # few grey levels: clipping bites
}
for name, img in cases.items():
    cv2.imwrite(os.path.join(out, f'clahe_{name}.png'), img)
    for clip, tiles in [(2.0, 8), (3.0, 8), (40.0, 4), (0.0, 8)]:
        dst = cv2.createCLAHE(clipLimit=clip, tileGridSize=(tiles, tiles)).apply(img)
        cv2.imwrite(os.path.join(out, f'clahe_{name}_c{clip:g}_t{tiles}.png'), dst)

# One sample of three frames: raw counts around a warm scene, each frame a little shifted.
H, W, bins = 48, 64, 30
field = smooth(H, W, 0, 1)
# Ranked to an even spread of values (spatially as smooth as before), so every bin is full.
field = np.argsort(np.argsort(field.reshape(-1))).reshape(H, W) / (H * W - 1.0)
base = 7000 + 2000 * field
raw = np.stack([base + rng.uniform(-25, 25) + 15 * rng.standard_normal((H, W))
                for _ in range(3)]).astype(np.float32)
np.save(os.path.join(out, 'sample_raw.npy'), raw)

# The shared window: the mean of the frames' minima and maxima, in float32.
frames = [torch.from_numpy(f.copy()) for f in raw]
tmin = np.float32(0)
tmax = np.float32(0)
for f in raw:
    tmin += np.float32(f.min())
    tmax += np.float32(f.max())
tmin /= np.float32(len(raw))
tmax /= np.float32(len(raw))
frames = [(torch.clamp(f, float(tmin), float(tmax)) - float(tmin)) / float(tmax - tmin) for f in frames]

# The joint rearrangement: a histogram of all frames, then each bin's values stretched to the
# bin's share of the pixels, frame by frame through per-bin masks.
joint = torch.cat([f.reshape(1, -1) for f in frames], 1)
hist = torch.histc(joint, bins=bins)
lo, hi = joint.min(), joint.max()
itv = (hi - lo) / bins
total = hist.sum()
result = []
for f in frames:
    mul = torch.zeros_like(f)
    add = torch.zeros_like(f)
    offset = lo.clone()
    for b in range(bins):
        mask = (f > lo + itv * b) & (f <= lo + itv * (b + 1))
        assert mask.any(), 'a frame without values in some bin; change the seed'
        share = hist[b] / total
        mul += mask * (share / itv)
        add += mask * (share / itv * -(lo + itv * b) + offset)
        offset += share
    result.append(mul * f + add)
rearranged = torch.stack(result).numpy().astype(np.float32)
np.save(os.path.join(out, 'sample_rearranged.npy'), rearranged)

clahe = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8))
eq = np.stack([clahe.apply((r * 255).astype(np.uint8)) for r in rearranged])
np.save(os.path.join(out, 'sample_clahe.npy'), eq.astype(np.float32))
print('wrote', out)
