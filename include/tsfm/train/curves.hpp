// curves.png of a run folder, rewritten after each epoch: the loss terms per step (each raw,
// faint, behind its moving average over max(1, steps / 40) steps) and the validation figures per
// epoch, read back from progress_log_full.csv and progress_log_summary.csv. With ground truth the
// validation panels are AbsRel beside the constant depth's, and the 5-frame ATE; without, the
// validation loss and its photometric terms.
#pragma once
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include "../core/error.hpp"
#include "../data/calib.hpp"
#include "../eval/plot.hpp"
#include "../io/detail/file.hpp"
#include "../io/image.hpp"

namespace tsfm::train {

// A CSV log's columns by name, as numbers (a cell that is not one: NaN). Rows whose cell count
// differs from the header's are left out (a row cut short by a kill).
struct CsvColumns {
  std::vector<std::string> names;
  std::vector<std::vector<double>> values;  // [column][row]

  const std::vector<double>* column(const std::string& name) const {
    for (std::size_t i = 0; i < names.size(); ++i)
      if (names[i] == name) return &values[i];
    return nullptr;
  }
};

inline CsvColumns parse_csv_columns(const std::string& text) {
  CsvColumns t;
  bool header = true;
  data::detail::for_each_line(text, [&](int, std::string_view line) {
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    std::vector<std::string> cells;
    std::size_t pos = 0;
    while (true) {
      const std::size_t comma = line.find(',', pos);
      cells.emplace_back(
          line.substr(pos, comma == std::string_view::npos ? line.npos : comma - pos));
      if (comma == std::string_view::npos) break;
      pos = comma + 1;
    }
    if (header) {
      t.names = cells;
      t.values.assign(cells.size(), {});
      header = false;
      return;
    }
    if (cells.size() != t.names.size()) return;
    for (std::size_t i = 0; i < cells.size(); ++i) {
      const auto v = data::detail::finite_number(cells[i]);
      t.values[i].push_back(v ? *v : NAN);
    }
  });
  return t;
}

namespace detail {
inline bool all_zero_or_missing(const std::vector<double>* v) {
  return !v || std::all_of(v->begin(), v->end(), [](double x) { return !(std::abs(x) > 0); });
}

// A chart of the given columns of the step log against its steps: each raw and faint, then its
// moving average. Columns that are missing or all zero (a term the mode does not have) are left
// out.
inline eval::Chart step_chart(const CsvColumns& full, const std::string& title,
                              const std::vector<std::string>& columns) {
  eval::Chart c;
  c.title = title;
  c.x_label = "step";
  const std::vector<double>* steps = full.column("step");
  if (!steps) return c;
  const int window = std::max(1, static_cast<int>(steps->size() / 40));
  int k = 0;
  for (const std::string& name : columns) {
    const std::vector<double>* y = full.column(name);
    const int colour = k++;
    if (all_zero_or_missing(y)) continue;
    eval::Series raw{"", *steps, *y, eval::faint(eval::series_colour(colour)), 0.6, false};
    eval::Series avg{name, *steps, eval::moving_average(*y, window), eval::series_colour(colour),
                     1.0,  false};
    c.series.push_back(std::move(raw));
    c.series.push_back(std::move(avg));
  }
  return c;
}

// A chart of the given columns of the epoch log against its epochs, with markers.
inline eval::Chart epoch_chart(const CsvColumns& summary, const std::string& title,
                               const std::vector<std::string>& columns,
                               const std::vector<std::string>& labels) {
  eval::Chart c;
  c.title = title;
  c.x_label = "epoch";
  const std::vector<double>* epochs = summary.column("epoch");
  if (!epochs) return c;
  for (std::size_t k = 0; k < columns.size(); ++k) {
    const std::vector<double>* y = summary.column(columns[k]);
    if (all_zero_or_missing(y)) continue;
    const bool floor = columns[k] == "const_abs_rel";
    c.series.push_back({labels[k], *epochs, *y,
                        floor ? eval::Rgb8{150, 150, 150} : eval::series_colour(int(k)), 1.0,
                        true});
  }
  return c;
}
}  // namespace detail

// The charts of a run from its two logs' texts.
inline std::vector<eval::Chart> learning_charts(const std::string& full_csv,
                                                const std::string& summary_csv) {
  const CsvColumns full = parse_csv_columns(full_csv), summary = parse_csv_columns(summary_csv);
  std::vector<eval::Chart> charts{
      detail::step_chart(full, "training loss", {"loss"}),
      detail::step_chart(full, "photometric terms", {"rec_T", "rec_V"}),
      detail::step_chart(full, "geometric consistency", {"gc_T", "gc_V"}),
      detail::step_chart(full, "smoothness", {"smooth"}),
  };
  if (summary.column("abs_rel")) {
    charts.push_back(detail::epoch_chart(summary, "validation AbsRel", {"abs_rel", "const_abs_rel"},
                                         {"model", "constant"}));
    charts.push_back(detail::epoch_chart(summary, "validation 5-frame ATE (m)", {"ate"}, {"ATE"}));
  } else {
    charts.push_back(detail::epoch_chart(summary, "validation loss", {"val_loss"}, {"loss"}));
    charts.push_back(detail::epoch_chart(summary, "validation photometric terms",
                                         {"val_rec_T", "val_rec_V"}, {"rec_T", "rec_V"}));
  }
  return charts;
}

// Several models' runs (a model: its seeds' run folders) for comparison_charts.
struct RunGroup {
  std::string label;
  std::vector<std::string> dirs;
};

// The validation curves of several models side by side, per epoch: AbsRel (beside the constant
// depth's) and the 5-frame ATE with ground truth, else the validation loss. A model with several
// runs shows each faint and their mean bold (over the epochs all its runs reached).
inline std::vector<eval::Chart> comparison_charts(const std::vector<RunGroup>& groups) {
  check(!groups.empty(), "comparison_charts: no runs");
  std::vector<std::vector<CsvColumns>> logs;
  bool gt = true;
  for (const RunGroup& g : groups) {
    check(!g.dirs.empty(), "comparison_charts: '", g.label, "' has no run folder");
    logs.emplace_back();
    for (const std::string& d : g.dirs) {
      const std::string path = d + "/progress_log_summary.csv";
      logs.back().push_back(
          parse_csv_columns(io::detail::read_text(path, std::uint64_t(1) << 30, "training log")));
      check(logs.back().back().column("epoch") != nullptr, path,
            ": not a training log (no 'epoch' column)");
      gt = gt && logs.back().back().column("abs_rel") != nullptr;
    }
  }
  const auto chart = [&](const std::string& title, const std::string& column) {
    eval::Chart c;
    c.title = title;
    c.x_label = "epoch";
    for (std::size_t k = 0; k < groups.size(); ++k) {
      const eval::Rgb8 colour = eval::series_colour(static_cast<int>(k));
      std::size_t rows = SIZE_MAX;
      for (const CsvColumns& t : logs[k]) rows = std::min(rows, t.column("epoch")->size());
      std::vector<double> x(rows), mean(rows, 0.0);
      for (const CsvColumns& t : logs[k]) {
        const std::vector<double>* y = t.column(column);
        if (!y) continue;
        if (logs[k].size() > 1)
          c.series.push_back({"", *t.column("epoch"), *y, eval::faint(colour), 0.6, false});
        for (std::size_t r = 0; r < rows; ++r)
          mean[r] += (*y)[r] / static_cast<double>(logs[k].size());
      }
      for (std::size_t r = 0; r < rows; ++r) x[r] = (*logs[k][0].column("epoch"))[r];
      std::string label = groups[k].label;
      if (logs[k].size() > 1) label += " (" + std::to_string(logs[k].size()) + " seeds)";
      c.series.push_back({label, x, mean, colour, 1.2, true});
    }
    return c;
  };
  std::vector<eval::Chart> charts;
  if (gt) {
    eval::Chart a = chart("validation AbsRel", "abs_rel");
    const CsvColumns& first = logs[0][0];
    a.series.push_back({"constant",
                        *first.column("epoch"),
                        *first.column("const_abs_rel"),
                        {150, 150, 150},
                        1.0,
                        false});
    charts.push_back(std::move(a));
    charts.push_back(chart("validation 5-frame ATE (m)", "ate"));
  } else {
    charts.push_back(chart("validation loss", "val_loss"));
  }
  return charts;
}

inline constexpr const char* kCurves = "curves.png";

// Writes dir/curves.png from the run's logs (atomically, as every file of a run).
inline void write_curves(const std::string& dir) {
  const std::uint64_t cap = std::uint64_t(1) << 30;
  const std::string full =
      io::detail::read_text(dir + "/progress_log_full.csv", cap, "training log");
  const std::string summary =
      io::detail::read_text(dir + "/progress_log_summary.csv", cap, "training log");
  io::write_png(dir + "/" + kCurves, eval::plot_charts(learning_charts(full, summary)));
}

}  // namespace tsfm::train
