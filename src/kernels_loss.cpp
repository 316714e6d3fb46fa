// The multi-spectral loss (and with it the pairwise terms and both warps) in float and double,
// instantiated once for the project's own targets (see kernels_conv.cpp).
#define TSFM_INSTANTIATE_LOSS
#include <tsfm/loss/multispectral.hpp>

namespace tsfm::loss {
TSFM_LOSS_KERNELS(, float)
TSFM_LOSS_KERNELS(, double)
}  // namespace tsfm::loss
