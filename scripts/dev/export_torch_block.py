"""Development aid (needs PyTorch; not a project dependency): writes
data/fixtures/torch_export_basic_block.safetensors, a torchvision BasicBlock(4 -> 8, stride 2)
state_dict exported the way users export checkpoints (float32, with num_batches_tracked as I64),
after a few training steps so the running stats are not at their defaults; and
data/fixtures/torch_export_basic_block_io.safetensors with an input and the block's outputs in
eval and train mode. The safetensors layout is written by hand, byte for byte what
safetensors.torch.save_file writes for these dtypes."""
import json, struct, sys, os, torch, numpy as np
from torchvision.models.resnet import BasicBlock
import torch.nn as nn

def save(path, tensors):
    header, blobs, off = {}, [], 0
    for k, v in tensors.items():
        a = v.detach().contiguous().numpy()
        dt = {np.float32: 'F32', np.int64: 'I64', np.float64: 'F64'}[a.dtype.type]
        b = a.astype(a.dtype.newbyteorder('<')).tobytes()
        header[k] = {'dtype': dt, 'shape': list(a.shape), 'data_offsets': [off, off + len(b)]}
        blobs.append(b); off += len(b)
    header['__metadata__'] = {'format': 'pt'}
    h = json.dumps(header, separators=(',', ':')).encode(); h += b' ' * ((8 - len(h) % 8) % 8)
    with open(path, 'wb') as f:
        f.write(struct.pack('<Q', len(h))); f.write(h); [f.write(b) for b in blobs]

torch.manual_seed(3)
block = BasicBlock(4, 8, stride=2, downsample=nn.Sequential(nn.Conv2d(4, 8, 1, 2, bias=False), nn.BatchNorm2d(8)))
opt = torch.optim.SGD(block.parameters(), lr=0.1)
for _ in range(3):
    opt.zero_grad(); block(torch.randn(2, 4, 8, 10) * 2 + 0.5).square().mean().backward(); opt.step()
out_dir = sys.argv[1] if len(sys.argv) > 1 else 'data/fixtures'
save(os.path.join(out_dir, 'torch_export_basic_block.safetensors'), block.state_dict())
x = torch.randn(2, 4, 8, 10)
block.eval(); y_eval = block(x)
block.train(); y_train = block(x)
save(os.path.join(out_dir, 'torch_export_basic_block_io.safetensors'), {'x': x, 'out_eval': y_eval, 'out_train': y_train})
