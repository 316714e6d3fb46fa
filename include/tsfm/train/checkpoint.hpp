// Training checkpoints: one safetensors file with the model's parameters and buffers under their
// PyTorch names (prefixed by the model's own visit), Adam's moments under "adam.exp_avg.<name>"
// and "adam.exp_avg_sq.<name>", and in the metadata the step, the epoch, Adam's step count and the
// RNG state. Written atomically (temporary file, then rename), so an interrupted save leaves the
// previous checkpoint intact. Loading is strict and all-or-nothing.
#pragma once
#include <string>

#include "../io/safetensors.hpp"
#include "../nn/module.hpp"
#include "../nn/weights.hpp"
#include "adam.hpp"

namespace tsfm {

struct TrainState {
  std::int64_t step = 0;   // optimiser steps taken
  std::int64_t epoch = 0;  // epochs completed
  std::uint64_t rng = 0;   // state of the trainer's Rng
};

// (name, parameter) for every parameter the model's visit walks: what Adam takes.
template <class T, class Model>
std::vector<std::pair<std::string, Var<T>*>> named_parameters(Model& model) {
  std::vector<std::pair<std::string, Var<T>*>> ps;
  model.visit("", [&](const std::string& name, nn::StateRef<T> r) {
    if (r.is_param()) ps.emplace_back(name, r.param);
  });
  return ps;
}

// Refuses (before writing anything) a state with a non-finite value: a checkpoint never holds
// one. With `previous`, the checkpoint at path is kept there (the generation before).
template <class T, class Model>
void save_checkpoint(const std::string& path, Model& model, const Adam<T>& opt, const TrainState& s,
                     const std::string& previous = "") {
  const auto finite = [&](const std::string& name, const Tensor<T>& t) {
    check(t.vec().allFinite(), path, ": refusing to write a checkpoint whose '", name,
          "' holds a non-finite value");
  };
  model.visit("", [&](const std::string& name, nn::StateRef<T> r) { finite(name, *r.tensor); });
  std::vector<io::WriteEntry> es = nn::state_entries<T>(model);
  for (const auto& slot : opt.slots()) {
    finite("adam.exp_avg." + slot.name, slot.exp_avg);
    finite("adam.exp_avg_sq." + slot.name, slot.exp_avg_sq);
    es.push_back(io::WriteEntry::of("adam.exp_avg." + slot.name, slot.exp_avg));
    es.push_back(io::WriteEntry::of("adam.exp_avg_sq." + slot.name, slot.exp_avg_sq));
  }
  io::write_safetensors(path, es,
                        {{"format", "tsfm-checkpoint"},
                         {"step", std::to_string(s.step)},
                         {"epoch", std::to_string(s.epoch)},
                         {"adam_step", std::to_string(opt.steps())},
                         {"rng", std::to_string(s.rng)}},
                        previous);
}

namespace detail {
inline std::uint64_t meta_u64(const io::SafeTensors& st, const std::string& path, const char* key) {
  const auto it = st.metadata().find(key);
  check(it != st.metadata().end(), path, ": checkpoint metadata has no '", key, "'");
  try {
    std::size_t used = 0;
    const unsigned long long v = std::stoull(it->second, &used);
    check(used == it->second.size(), "");
    return v;
  } catch (...) {
    throw Error(tsfm::detail::cat(path, ": checkpoint metadata '", key, "' is '", it->second,
                                  "', expected a non-negative integer"));
  }
}
}  // namespace detail

// Restores the model, Adam's moments and step count from a parsed checkpoint (`path` names it in
// the messages); returns the trainer state. All or nothing: on an error nothing has changed.
template <class T, class Model>
TrainState load_checkpoint(const io::SafeTensors& st, const std::string& path, Model& model,
                           Adam<T>& opt) {
  check(st.metadata().count("format") && st.metadata().at("format") == "tsfm-checkpoint", path,
        ": not a training checkpoint (its metadata has no format 'tsfm-checkpoint')");
  TrainState s;
  s.step = std::int64_t(detail::meta_u64(st, path, "step"));
  s.epoch = std::int64_t(detail::meta_u64(st, path, "epoch"));
  s.rng = detail::meta_u64(st, path, "rng");
  const auto adam_step = std::int64_t(detail::meta_u64(st, path, "adam_step"));
  const auto finite = [&](const std::string& key, Tensor<T> t) {
    check(t.vec().allFinite(), path, ": '", key, "' holds a non-finite value");
    return t;
  };
  auto moment = [&](const std::string& key, const Shape& shape) {
    check(st.has(key), path, ": checkpoint has no optimiser state '", key, "'");
    const std::vector<std::int64_t>& dims = st.info(key).shape;
    bool same = dims.size() == std::size_t(shape.rank());
    for (std::size_t i = 0; same && i < dims.size(); ++i) same = dims[i] == shape[int(i)];
    check(same, path, ": '", key, "' is ", nn::detail::shape_of(dims), ", expected ", shape.str());
    return finite(key, st.tensor<T>(key));
  };
  std::vector<Tensor<T>> m, v;
  for (const auto& slot : opt.slots()) {
    m.push_back(moment("adam.exp_avg." + slot.name, slot.exp_avg.shape()));
    v.push_back(moment("adam.exp_avg_sq." + slot.name, slot.exp_avg.shape()));
  }
  // The model's keys, strictly; Adam's were read above.
  nn::detail::load_strict<T>(
      st, path, [&](auto&& f) { model.visit("", f); }, finite, "adam.");
  for (std::size_t i = 0; i < opt.slots().size(); ++i) {
    opt.slots()[i].exp_avg = std::move(m[i]);
    opt.slots()[i].exp_avg_sq = std::move(v[i]);
  }
  opt.set_steps(adam_step);
  return s;
}

template <class T, class Model>
TrainState load_checkpoint(const std::string& path, Model& model, Adam<T>& opt) {
  return load_checkpoint(io::SafeTensors::read(path), path, model, opt);
}

}  // namespace tsfm
