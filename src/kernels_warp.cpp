// The sampler, SSIM, the flow-reversal splat and the inverse warp in float and double,
// instantiated once for the project's own targets (see kernels_conv.cpp).
#define TSFM_INSTANTIATE_SAMPLER
#define TSFM_INSTANTIATE_SSIM
#define TSFM_INSTANTIATE_SPLAT
#define TSFM_INSTANTIATE_INVERSE_WARP
#include <tsfm/geometry/flow_reversal.hpp>
#include <tsfm/geometry/inverse_warp.hpp>
#include <tsfm/ops/sampler.hpp>
#include <tsfm/ops/ssim.hpp>

namespace tsfm {
TSFM_SAMPLER_KERNELS(, float)
TSFM_SAMPLER_KERNELS(, double)
TSFM_SSIM_KERNELS(, float)
TSFM_SSIM_KERNELS(, double)
TSFM_SPLAT_KERNELS(, float)
TSFM_SPLAT_KERNELS(, double)
TSFM_INVERSE_WARP_KERNELS(, float)
TSFM_INVERSE_WARP_KERNELS(, double)
}  // namespace tsfm
