// tsfm: self-supervised depth and ego-motion from monocular thermal video, in C++17.
// The umbrella header; each layer includes only those beneath it.
#pragma once

#include "core/error.hpp"
#include "core/gradcheck.hpp"
#include "core/parallel.hpp"
#include "core/rng.hpp"
#include "core/tape.hpp"
#include "core/tensor.hpp"

#include "ops/activation.hpp"
#include "ops/batchnorm.hpp"
#include "ops/conv.hpp"
#include "ops/elementwise.hpp"
#include "ops/pad.hpp"
#include "ops/pool.hpp"
#include "ops/reduce.hpp"
#include "ops/shape.hpp"
#include "ops/upsample.hpp"
