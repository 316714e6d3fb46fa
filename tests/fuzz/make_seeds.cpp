// Writes the fuzzers' seed corpora (tests/fuzz/corpus/<harness>/) from the project's own files and
// writers: small PNGs, NPYs and safetensors of each kind the loaders take, the shipped sample's
// calibration, pose and split files, and a run's run.json. The output is committed; run it again
// (scripts/fuzz --seeds) when a format changes.
// Usage: fuzz_make_seeds SAMPLE_DIR OUT_DIR
#include <filesystem>
#include <fstream>
#include <iostream>

#include "tsfm/io/image.hpp"
#include "tsfm/io/npy.hpp"
#include "tsfm/io/npy_dict.hpp"
#include "tsfm/io/safetensors.hpp"
#include "tsfm/nn/weights.hpp"
#include "tsfm/train/trainer.hpp"

namespace fs = std::filesystem;
using namespace tsfm;

namespace {
void copy_head(const fs::path& from, const fs::path& to, int lines) {
  std::ifstream in(from);
  std::string all, line;
  for (int i = 0; i < lines && std::getline(in, line); ++i) all += line + "\n";
  io::detail::write_file_atomic(to.string(), all);
}

template <class Img>
Img ramp(int w, int h, int c, int scale) {
  Img img{w, h, c, {}};
  for (int i = 0; i < w * h * c; ++i)
    img.data.push_back(static_cast<decltype(img.data[0] + 0)>(i * scale));
  return img;
}

// The entries of `model`'s state with at most max_numel values (real names and shapes, small data).
template <class Model>
std::vector<io::WriteEntry> small_state(Model& model, const std::string& prefix, Index max_numel) {
  std::vector<io::WriteEntry> es;
  model.visit(prefix, [&](const std::string& name, nn::StateRef<float> r) {
    if (r.tensor->numel() <= max_numel) es.push_back(io::WriteEntry::of(name, *r.tensor));
  });
  return es;
}
}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::cerr << "usage: fuzz_make_seeds SAMPLE_DIR OUT_DIR\n";
    return 2;
  }
  const fs::path sample = argv[1], out = argv[2];
  const fs::path seq = sample / "indoor_dark_slow_00";
  for (const char* h : {"png", "npy", "npy_dict", "safetensors", "weights", "checkpoint", "calib",
                        "poses", "split", "run_json"})
    fs::create_directories(out / h);
  const auto at = [&](const char* h, const std::string& f) { return (out / h / f).string(); };

  // PNG: each colour type and depth the reader takes, compressed and stored, and a real frame.
  io::write_png(at("png", "grey16.png"), ramp<io::Image16>(7, 5, 1, 997));
  io::write_png(at("png", "grey16_stored.png"), ramp<io::Image16>(4, 3, 1, 4099), {0, 0});
  io::write_png(at("png", "grey8.png"), ramp<io::Image8>(6, 4, 1, 11));
  io::write_png(at("png", "rgb8.png"), ramp<io::Image8>(5, 3, 3, 7), {8, 4});
  io::write_png(at("png", "rgba8.png"), ramp<io::Image8>(4, 4, 4, 5));
  io::write_png(at("png", "greya8.png"), ramp<io::Image8>(3, 3, 2, 9));
  io::write_png(at("png", "rgb16.png"), ramp<io::Image16>(3, 3, 3, 1543));
  {
    const io::ThermalImage t = io::read_thermal_png((seq / "Thermal" / "000000.png").string());
    io::Image16 crop{16, 12, 1, {}};
    for (int y = 0; y < 12; ++y)
      for (int x = 0; x < 16; ++x) crop.data.push_back(t.data[std::size_t(y) * t.width + x]);
    io::write_png(at("png", "thermal_crop.png"), crop);
  }

  // NPY: float32 and float64, ranks 0 to 4.
  const std::vector<float> f(24, 1.5f);
  const std::vector<double> d(24, -2.25);
  io::write_npy(at("npy", "f4_3x4.npy"), f.data(), {3, 4});
  io::write_npy(at("npy", "f8_2.npy"), d.data(), {2});
  io::write_npy(at("npy", "f8_scalar.npy"), d.data(), {});
  io::write_npy(at("npy", "f4_1x2x3x4.npy"), f.data(), {1, 2, 3, 4});

  // Pickled dicts: the files NumPy wrote (data/fixtures/pickle: protocols 2 to 5, every element
  // type, a pickle calling os.system), and one of the project's writer.
  for (const auto& e : fs::directory_iterator(sample / ".." / "fixtures" / "pickle"))
    fs::copy_file(e.path(), out / "npy_dict" / e.path().filename(),
                  fs::copy_options::overwrite_existing);
  io::write_npy_dict(at("npy_dict", "tsfm_written.npy"),
                     {{"K_thrL", {{3, 3}, {400, 0, 160, 0, 400, 128, 0, 0, 1}}},
                      {"T_nir2thr", {{3, 1}, {-31, 4, 2}}}});

  // safetensors: every dtype, a scalar, an empty tensor, metadata.
  {
    std::vector<io::WriteEntry> es;
    Tensor<float> a({2, 3});
    for (Index i = 0; i < a.numel(); ++i) a[i] = float(i) - 2.5f;
    es.push_back(io::WriteEntry::of("a", a));
    es.push_back(io::WriteEntry::of("b", Tensor<double>({1})));
    es.push_back(io::WriteEntry::int64s("steps", {1, -2, 3}));
    io::WriteEntry h{"half", io::DType::F16, {2}, {0x00, 0x3c, 0x00, 0xc0}};
    io::WriteEntry bf{"bf16", io::DType::BF16, {2}, {0x80, 0x3f, 0x00, 0x40}};
    io::WriteEntry scalar{"scalar", io::DType::F32, {}, {0, 0, 0x80, 0x3f}};
    io::WriteEntry empty{"empty", io::DType::F32, {0, 3}, {}};
    es.push_back(h), es.push_back(bf), es.push_back(scalar), es.push_back(empty);
    io::write_safetensors(at("safetensors", "dtypes.safetensors"), es, {{"format", "pt"}});
  }

  // Weights and a checkpoint with the real names and shapes, the small tensors only (a whole
  // network is tens of MB).
  train::TrainModel model(1, 0);
  io::write_safetensors(at("weights", "dispnet_small.safetensors"),
                        small_state(model.disp, "", 256), {{"format", "pt"}});
  io::write_safetensors(at("weights", "posenet_small.safetensors"),
                        small_state(model.pose, "", 256), {{"format", "pt"}});
  io::write_safetensors(at("weights", "imagenet_small.safetensors"),
                        small_state(model.disp.encoder, "", 64), {{"format", "pt"}});
  {
    std::vector<io::WriteEntry> es = small_state(model, "", 64);
    for (const auto& e : small_state(model, "", 64)) {
      io::WriteEntry m = e, v = e;
      m.name = "adam.exp_avg." + e.name, v.name = "adam.exp_avg_sq." + e.name;
      es.push_back(m), es.push_back(v);
    }
    io::write_safetensors(at("checkpoint", "small.safetensors"), es,
                          {{"format", "tsfm-checkpoint"},
                           {"step", "400"},
                           {"epoch", "1"},
                           {"adam_step", "400"},
                           {"rng", "12345"}});
  }

  // The sample's text files.
  for (const char* c : {"cam_T.txt", "cam_RGB.txt", "Tr_T2RGB.txt"})
    fs::copy_file(seq / c, out / "calib" / c, fs::copy_options::overwrite_existing);
  // The YAML calibrations: OpenCV's and ROS's intrinsics (tsfm-infer --intrinsics), ViViD's
  // calib_ther_to_rgb.yaml.
  io::detail::write_file_atomic(at("calib", "opencv_camera_matrix.yaml"), R"(%YAML:1.0
---
image_width: 640
image_height: 512
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.1025e+02, 0., 3.195e+02, 0., 4.1025e+02,
       2.555e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.1, 0.01, 0., 0., 0. ]
)");
  io::detail::write_file_atomic(at("calib", "ros_camera_info.yaml"), R"(image_width: 640
image_height: 512
camera_name: boson
camera_matrix:
  rows: 3
  cols: 3
  data: [410.25, 0, 319.5, 0, 410.25, 255.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.1, 0.01, 0, 0, 0]
)");
  io::detail::write_file_atomic(at("calib", "vivid_calib_ther_to_rgb.yaml"), R"(%YAML:1.0
calib_time: synthetic
K_Thermal: 400 0 320 0 401 256 0 0 1
K_RGB: 600 0 640 0 601 512 0 0 1
R: 1 0 0 0 1 0 0 0 1
T: 0.1 -0.02 0.003
)");
  copy_head(seq / "poses_T.txt", out / "poses" / "poses_T.txt", 3);
  for (const char* s : {"train_indoor.txt", "test_indoor.txt"})
    fs::copy_file(sample / s, out / "split" / s, fs::copy_options::overwrite_existing);

  // run.json as the trainer writes it, and a validation history.
  const nlohmann::ordered_json run{
      {"settings", train::TrainConfig{}.settings()}, {"threads", 2}, {"ranks", 1}};
  io::detail::write_file_atomic(at("run_json", "run.json"), run.dump(1) + "\n");
  io::detail::write_file_atomic(at("run_json", "validation.json"),
                                "[\n {\"epoch\": 1, \"value\": 0.25},\n {\"epoch\": 2, \"value\": "
                                "0.2}\n]\n");
  std::cout << "seeds written under " << out << "\n";
  return 0;
}
