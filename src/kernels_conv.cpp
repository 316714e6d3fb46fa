// The heavy kernels in float and double, instantiated once for the project's own targets, whose
// headers (under TSFM_COMPILED) declare them `extern template`: the convolutions, batch norm and
// max pool here, the samplers and warps in kernels_warp.cpp.
#define TSFM_INSTANTIATE_CONV
#define TSFM_INSTANTIATE_BATCHNORM
#define TSFM_INSTANTIATE_POOL
#include <tsfm/ops/batchnorm.hpp>
#include <tsfm/ops/conv.hpp>
#include <tsfm/ops/pool.hpp>

namespace tsfm {
TSFM_CONV_KERNELS(, float)
TSFM_CONV_KERNELS(, double)
TSFM_BATCHNORM_KERNELS(, float)
TSFM_BATCHNORM_KERNELS(, double)
TSFM_POOL_KERNELS(, float)
TSFM_POOL_KERNELS(, double)
}  // namespace tsfm
