"""Development aid (needs NumPy; not a project dependency): writes data/fixtures/pickle/, the
pickled .npy files the restricted reader of MS2's calib.npy is tested on.

- calib_p{2,3,4,5}.npy: an MS2-style calibration dict (the keys MS2's loader reads), as
  np.save writes it (protocol 3) and as the other protocols write the same object array;
- kinds.npy: float32, int16, uint8, bool, a Fortran-order array, a NumPy scalar, a Python float;
- hostile_os_system.npy: a pickle that would run os.system on load (never run by the reader);
- hostile_big_endian.npy: a big-endian float64 array (refused, not misread).
The values are fixed, and tests/test_pickle.cpp checks them."""
import io, os, pickle, sys
import numpy as np

out = sys.argv[1] if len(sys.argv) > 1 else 'data/fixtures/pickle'
os.makedirs(out, exist_ok=True)

def K(f, cx, cy):
    return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], dtype=np.float64)

def R(deg):
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

calib = {
    'K_rgbL': K(764.5, 640.25, 255.75), 'K_rgbR': K(763.0, 641.0, 256.0),
    'K_nirL': K(771.0, 300.5, 170.5), 'K_nirR': K(770.0, 301.0, 171.0),
    'K_thrL': K(410.25, 319.5, 127.5), 'K_thrR': K(409.75, 320.5, 128.5),
    'R_rgbR': R(0.5), 'T_rgbR': np.array([[-299.5], [1.25], [-0.75]]),
    'R_nirR': R(-0.25), 'T_nirR': np.array([[-301.0], [0.5], [1.5]]),
    'R_thrR': R(0.125), 'T_thrR': np.array([[-300.25], [-1.0], [2.0]]),
    'R_nir2thr': R(1.0), 'T_nir2thr': np.array([[120.0], [-35.5], [10.25]]),
    'R_nir2rgb': R(-2.0), 'T_nir2rgb': np.array([[-60.0], [20.0], [-5.0]]),
}

def npy_header():
    h = "{'descr': '|O', 'fortran_order': False, 'shape': (), }"
    total = (10 + len(h) + 1 + 63) // 64 * 64
    h = h + ' ' * (total - 10 - len(h) - 1) + '\n'
    return b'\x93NUMPY\x01\x00' + len(h).to_bytes(2, 'little') + h.encode()

def save_protocol(path, obj, protocol):
    with open(path, 'wb') as f:
        f.write(npy_header())
        pickle.dump(np.array(obj, dtype=object) if not isinstance(obj, np.ndarray) else obj, f,
                    protocol=protocol)

np.save(os.path.join(out, 'calib_p3.npy'), calib)
for p in (2, 4, 5):
    arr = np.empty((), dtype=object)
    arr[()] = calib
    save_protocol(os.path.join(out, f'calib_p{p}.npy'), arr, p)

kinds = {
    'f32': np.array([[1.5, -2.25], [3.0, 4.125]], dtype=np.float32),
    'i16': np.array([-3, 7, -32768], dtype=np.int16),
    'u8': np.array([0, 255, 17], dtype=np.uint8),
    'bool': np.array([True, False, True]),
    'fortran': np.asfortranarray(np.arange(6, dtype=np.float64).reshape(2, 3)),
    'scalar': np.float64(2.5),
    'pyfloat': -0.125,
}
np.save(os.path.join(out, 'kinds.npy'), kinds)
arr = np.empty((), dtype=object)
arr[()] = kinds
save_protocol(os.path.join(out, 'kinds_p5.npy'), arr, 5)

class Evil:
    def __reduce__(self):
        return (os.system, ('echo this must never run',))
arr = np.empty((), dtype=object)
arr[()] = {'K_thrL': Evil()}
save_protocol(os.path.join(out, 'hostile_os_system.npy'), arr, 3)

np.save(os.path.join(out, 'hostile_big_endian.npy'), {'K_thrL': np.eye(3).astype('>f8')})
