// The conv layers of DispResNet at a 256×320 input, batch 4, with the input size each one sees:
// the shapes bench_conv and bench_gemm time (and ../shared/anchors/bench_onednn.cpp).
#pragma once
#include <tsfm/core/tensor.hpp>

namespace tsfm::bench {
struct ConvShape {
  const char* name;
  Index cin, cout, h, w, k, stride;
};
inline constexpr ConvShape kConvShapes[] = {
    {"enc.conv1 7x7/2 1->64 256x320", 1, 64, 256, 320, 7, 2},
    {"enc.layer1 3x3 64->64 64x80", 64, 64, 64, 80, 3, 1},
    {"enc.layer2 3x3/2 64->128 64x80", 64, 128, 64, 80, 3, 2},
    {"enc.layer2 3x3 128->128 32x40", 128, 128, 32, 40, 3, 1},
    {"enc.layer3 3x3 256->256 16x20", 256, 256, 16, 20, 3, 1},
    {"enc.layer4 3x3 512->512 8x10", 512, 512, 8, 10, 3, 1},
    {"dec.upconv4 3x3 512->256 8x10", 512, 256, 8, 10, 3, 1},
    {"dec.iconv4 3x3 512->256 16x20", 512, 256, 16, 20, 3, 1},
    {"dec.iconv3 3x3 256->128 32x40", 256, 128, 32, 40, 3, 1},
    {"dec.iconv2 3x3 128->64 64x80", 128, 64, 64, 80, 3, 1},
    {"dec.iconv1 3x3 96->32 128x160", 96, 32, 128, 160, 3, 1},
    {"dec.iconv0 3x3 32->16 256x320", 32, 16, 256, 320, 3, 1},
    {"dec.disp0 3x3 16->1 256x320", 16, 1, 256, 320, 3, 1},
};
inline constexpr Index kBatch = 4;
}  // namespace tsfm::bench
