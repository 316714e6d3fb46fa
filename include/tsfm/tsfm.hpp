// tsfm: self-supervised depth and ego-motion from monocular thermal video, in C++17.
// The umbrella header; each tier includes only those beneath it (docs/architecture.md):
// core → io, thermal → ops → geometry → nn → loss → data → eval → train. The synthetic world
// (synth/, beside eval) is not included here: #include <tsfm/synth/world.hpp>.
#pragma once

#include "core/error.hpp"
#include "core/gradcheck.hpp"
#include "core/parallel.hpp"
#include "core/recompute.hpp"
#include "core/rng.hpp"
#include "core/scene.hpp"
#include "core/tape.hpp"
#include "core/tensor.hpp"

#include "ops/activation.hpp"
#include "ops/batchnorm.hpp"
#include "ops/conv.hpp"
#include "ops/elementwise.hpp"
#include "ops/fused.hpp"
#include "ops/pad.hpp"
#include "ops/pool.hpp"
#include "ops/reduce.hpp"
#include "ops/sampler.hpp"
#include "ops/shape.hpp"
#include "ops/ssim.hpp"
#include "ops/upsample.hpp"

#include "geometry/flow_reversal.hpp"
#include "geometry/forward_warp.hpp"
#include "geometry/inverse_warp.hpp"
#include "geometry/pose.hpp"

#include "nn/disp_resnet.hpp"
#include "nn/module.hpp"
#include "nn/net_files.hpp"
#include "nn/pose_resnet.hpp"
#include "nn/resnet.hpp"
#include "nn/weights.hpp"
#include "loss/multispectral.hpp"
#include "loss/pairwise.hpp"
#include "loss/smoothness.hpp"

#include "thermal/colormap.hpp"
#include "thermal/radiometry.hpp"
#include "thermal/representation.hpp"

#include "io/image.hpp"
#include "io/npy.hpp"
#include "io/safetensors.hpp"

#include "data/augment.hpp"
#include "data/calib.hpp"
#include "data/dataset.hpp"
#include "data/frame.hpp"
#include "data/layout.hpp"
#include "data/loader.hpp"
#include "data/pose.hpp"

#include "train/adam.hpp"
#include "train/checkpoint.hpp"
#include "train/step.hpp"
#include "train/trainer.hpp"
#include "eval/depth_metrics.hpp"
#include "eval/evaluate.hpp"
#include "eval/infer.hpp"
#include "eval/pose_metrics.hpp"
#include "eval/trajectory.hpp"
