// The scene type of a recording, indoor or outdoor, and what it sets by default, in one place:
//                     indoor                        outdoor
//   thermal range τ   10-40 °C                      0-30 °C
//   GT depth cap      10 m                          80 m
//   loss preset       [γT, γV, λT, λV] =            [0.85, 0.30, 1.0, 0.1]
//                     [0.15, 0.85, 0.25, 1.0]
//   splits            train_indoor.txt, val_indoor.txt, test_indoor.txt; *_outdoor.txt
// Plain numbers at the bottom of the layers: thermal/, loss/, data/, eval/ and train/ build their
// own types from them (thermal::ThermalRange::of, loss::LossConfig::preset).
#pragma once
#include <string>

#include "error.hpp"

namespace tsfm {

enum class Scene { Indoor, Outdoor };

struct SceneDefaults {
  double t_min, t_max;                          // τ in °C
  double depth_cap;                             // metres
  double gamma_T, gamma_V, lambda_T, lambda_V;  // the loss preset
};

inline constexpr SceneDefaults scene_defaults(Scene s) {
  return s == Scene::Outdoor ? SceneDefaults{0, 30, 80, 0.85, 0.30, 1.0, 0.1}
                             : SceneDefaults{10, 40, 10, 0.15, 0.85, 0.25, 1.0};
}

inline const char* scene_name(Scene s) { return s == Scene::Outdoor ? "outdoor" : "indoor"; }

inline Scene parse_scene(const std::string& s) {
  if (s == "indoor") return Scene::Indoor;
  if (s == "outdoor") return Scene::Outdoor;
  throw Error("scene type must be indoor or outdoor, got '" + s + "'");
}

enum class Split { Train, Val, Test };

// The split file of a scene type: "train_indoor.txt", ..., "test_outdoor.txt".
inline std::string split_name(Scene s, Split k) {
  const char* kind = k == Split::Train ? "train" : k == Split::Val ? "val" : "test";
  return std::string(kind) + "_" + scene_name(s) + ".txt";
}

// The scene type of a split file known only by its name: outdoor when the name says "outdoor".
inline Scene scene_of_split(const std::string& split) {
  return split.find("outdoor") != std::string::npos ? Scene::Outdoor : Scene::Indoor;
}

}  // namespace tsfm
