"""Development aid (needs Debian's python3-torch and python3-numpy; not project dependencies):
writes data/fixtures/premultiply_rotation.safetensors, the PyTorch float64 reference of
premultiply_rotation (geometry/pose.hpp; tests/test_derotate.cpp reads it): a residual pose from
pose vectors through the reference's pose_vec2mat (R = Rx·Ry·Rz), premultiplied by fixed
rotations. It holds the inputs pose and R, the output mat, the upstream weights w_mat and the
gradient d_pose of sum(w_mat * mat), in the layout of the engine's other op fixtures. Written
with torch 1.13."""
import json, os, struct, sys
import torch

torch.set_default_dtype(torch.float64)
out_dir = sys.argv[1] if len(sys.argv) > 1 else 'data/fixtures'
g = torch.Generator().manual_seed(31)


def save(path, tensors, meta):
    header, blobs, off = {}, [], 0
    for k, v in tensors.items():
        b = v.detach().contiguous().numpy().astype('<f8').tobytes()
        header[k] = {'dtype': 'F64', 'shape': list(v.shape), 'data_offsets': [off, off + len(b)]}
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


def euler2mat(a):  # (B, 3) -> (B, 3, 3), R = Rx·Ry·Rz as the reference's inverse_warp
    x, y, z = a[:, 0], a[:, 1], a[:, 2]
    o, i = torch.zeros_like(x), torch.ones_like(x)
    X = torch.stack([i, o, o, o, x.cos(), -x.sin(), o, x.sin(), x.cos()], 1).view(-1, 3, 3)
    Y = torch.stack([y.cos(), o, y.sin(), o, i, o, -y.sin(), o, y.cos()], 1).view(-1, 3, 3)
    Z = torch.stack([z.cos(), -z.sin(), o, z.sin(), z.cos(), o, o, o, i], 1).view(-1, 3, 3)
    return X @ Y @ Z


pose = (torch.randn(4, 6, generator=g) * 0.1).requires_grad_()
R = euler2mat(torch.randn(4, 3, generator=g) * 0.2)
P = torch.cat([euler2mat(pose[:, 3:]), pose[:, :3].unsqueeze(2)], 2)
mat = R @ P
w = torch.randn(mat.shape, generator=g)
(d_pose,) = torch.autograd.grad((w * mat).sum(), [pose])
save(os.path.join(out_dir, 'premultiply_rotation.safetensors'),
     {'pose': pose.detach(), 'R': R, 'mat': mat.detach(), 'w_mat': w, 'd_pose': d_pose},
     {'op': 'R @ pose_vec2mat(pose)'})
print('wrote', out_dir)
