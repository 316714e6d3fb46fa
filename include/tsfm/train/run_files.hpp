// The JSON files of a run folder that a resume reads back: run.json (the settings the run's
// numbers depend on, its thread and rank counts) and validation.json (each epoch's validation
// figure). Parsed strictly from text, so that a hand-edited or damaged file is an error naming
// it, never a crash; the size limit is checked before reading (docs/reliability.md).
#pragma once
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>

#include "../core/error.hpp"
#include "../io/detail/file.hpp"
#include "../io/detail/json_depth.hpp"

namespace tsfm::train {

inline constexpr std::uint64_t kMaxRunFile = std::uint64_t(1) << 24;

struct RunFile {
  nlohmann::ordered_json settings;  // field -> value, as TrainConfig::settings() writes them
  int threads = 1;
  int ranks = 1;  // 1 where the file predates data parallel runs
};

// {"settings": {field: value, ...}, "threads": n, "ranks": n}; `name` for the messages.
inline RunFile parse_run_file(const std::string& text, const std::string& name) {
  check(io::detail::json_depth_ok(text.data(), text.size()), name, ": nests deeper than ",
        io::detail::kMaxJsonDepth, " levels");
  const auto j = nlohmann::ordered_json::parse(text, nullptr, false);
  const auto positive_int = [&](const char* key) {
    return j.contains(key) && j[key].is_number_integer() && j[key].get<std::int64_t>() >= 1 &&
           j[key].get<std::int64_t>() <= std::numeric_limits<int>::max();
  };
  check(!j.is_discarded() && j.is_object() && j.contains("settings") && j["settings"].is_object() &&
            positive_int("threads"),
        name, ": expected {\"settings\": {field: value, ...}, \"threads\": a positive integer}");
  RunFile r;
  r.settings = j["settings"];
  r.threads = j["threads"].get<int>();
  if (j.contains("ranks")) {
    if (!positive_int("ranks"))
      throw Error(tsfm::detail::cat(name, ": \"ranks\" must be a positive integer, found ",
                                    j["ranks"].dump().substr(0, 200)));
    r.ranks = j["ranks"].get<int>();
  }
  return r;
}

// The entries {"epoch": e, "value": v} of validation.json with e <= epoch (later ones were
// written after the checkpoint a resume starts from), in the file's order.
inline nlohmann::json parse_history(const std::string& text, const std::string& name,
                                    std::int64_t epoch) {
  check(io::detail::json_depth_ok(text.data(), text.size()), name, ": nests deeper than ",
        io::detail::kMaxJsonDepth, " levels");
  const auto j = nlohmann::json::parse(text, nullptr, false);
  check(!j.is_discarded() && j.is_array(), name, ": expected a JSON array of {epoch, value}");
  nlohmann::json kept = nlohmann::json::array();
  for (const auto& e : j) {
    const bool ok = e.is_object() && e.contains("epoch") && e["epoch"].is_number_integer() &&
                    e.contains("value") && e["value"].is_number() &&
                    std::isfinite(e["value"].get<double>());
    if (!ok)
      throw Error(tsfm::detail::cat(
          name, ": expected entries {\"epoch\": integer, \"value\": finite number}, got ",
          e.dump().substr(0, 200)));
    if (e["epoch"].get<std::int64_t>() <= epoch) kept.push_back(e);
  }
  return kept;
}

}  // namespace tsfm::train
