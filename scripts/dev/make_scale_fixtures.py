"""Development aid (needs Debian's python3-torch and python3-numpy; not project dependencies):
writes data/fixtures/scale_by.safetensors and scale_by_translation.safetensors, the PyTorch
float64 reference of ops::scale_by (tests/test_elementwise.cpp reads them). Each file holds the
inputs x and s, the output out, the upstream weights w_out and the gradients d_x and d_s of
sum(w_out * out), in the layout of the engine's other op fixtures. Written with torch 1.13."""
import json, os, struct, sys
import numpy as np, torch

torch.set_default_dtype(torch.float64)
out_dir = sys.argv[1] if len(sys.argv) > 1 else 'data/fixtures'
g = torch.Generator().manual_seed(23)


def save(path, tensors, meta):
    header, blobs, off = {}, [], 0
    for k, v in tensors.items():
        a = v.detach().contiguous().numpy().astype('<f8')
        b = a.tobytes()
        header[k] = {'dtype': 'F64', 'shape': list(a.shape), 'data_offsets': [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    header['__metadata__'] = meta
    h = json.dumps(header, separators=(',', ':')).encode()
    h += b' ' * ((8 - len(h) % 8) % 8)
    with open(path, 'wb') as f:
        f.write(struct.pack('<Q', len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def case(name, x, s, f, op):
    x = x.clone().requires_grad_()
    s = s.clone().requires_grad_()
    out = f(x, s)
    w = torch.randn(out.shape, generator=g)
    dx, ds = torch.autograd.grad((w * out).sum(), [x, s])
    save(os.path.join(out_dir, name + '.safetensors'),
         {'x': x.detach(), 's': s.detach(), 'out': out.detach(), 'w_out': w, 'd_x': dx, 'd_s': ds},
         {'op': op})


# A depth map times a learned unit.
case('scale_by', torch.rand(2, 1, 4, 5, generator=g) * 5 + 0.1, torch.tensor([2.7]),
     lambda x, s: x * s, 'x * s, s one value')
# Pose vectors (N, 6): the translations [:, :3] times the unit, the rotations as they are.
case('scale_by_translation', torch.randn(3, 6, generator=g) * 0.05, torch.tensor([14.0]),
     lambda x, s: torch.cat([x[:, :3] * s, x[:, 3:]], 1), 'x[:, :3] * s, x[:, 3:] unchanged')
print('wrote', out_dir)
