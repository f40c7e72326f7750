// BF16 linear layers for the denoiser's hot loop (`--precision bf16`): bfloat16 weights and
// activations, products accumulated in float by vdpbf16ps (AVX512-BF16), the epilogue (bias,
// gate, shift, residual, ReLU) in float. The kernels are compiled for AVX512-BF16 whatever the
// build targets and must only be called where bf16_available() (core/base/precision.h) is true.
//
// Dimension letters as in nn.h: R rows, I input width, O output width.
#pragma once

#include <cstdint>
#include <vector>

#include "core/base/precision.h"
#include "core/model/nn.h"

namespace dice {

// Round to nearest even, as vcvtne2ps2bf16 does; NaN stays a (quiet) NaN.
uint16_t float_to_bf16(float v);
float bf16_to_float(uint16_t v);

// vdpbf16ps consumes pairs of inputs, so a bf16 activation row holds an even number of values
// (the last one 0 when I is odd).
inline int bf16_row_width(int I) { return (I + 1) & ~1; }

// A Linear weight rounded to bf16 and packed into panels of kPanel outputs: for input pair kk,
// panel p holds (weight[p·kPanel + j, 2kk], weight[p·kPanel + j, 2kk + 1]) at
// [(kk·kPanel + j)·2 + {0, 1}] (zero past O and past I), so one 64-byte load feeds 16 lanes.
struct PackedLinearBf16 {
  int I = 0, O = 0;
  std::vector<uint16_t> panels;  // ceil(O/kPanel)·(bf16_row_width(I)/2)·kPanel·2
  std::vector<float> bias;       // O (zeros when the layer has none), kept in float
};
PackedLinearBf16 pack_linear_bf16(const float* weight, const float* bias, int I, int O);

// out[R × bf16_row_width(I)] (row stride ldo ≥ that) = in[R×I] (stride ldi) rounded to bf16.
void to_bf16_rows(uint16_t* out, int ldo, const float* in, int ldi, int R, int I);

// out[R×O] (stride ldo) = epilogue(in · Wᵀ + b), in being bf16 rows of to_bf16_rows (stride
// ldi). Each output sums its products in input-pair order, so as in linear_packed a row's
// result does not depend on R or on the other rows.
void linear_packed_bf16(float* out, int ldo, const uint16_t* in, int ldi, int R,
                        const PackedLinearBf16& layer, const Epilogue& epilogue = {});
// The same, with the result rounded to bf16 rows (width bf16_row_width(O)): for a layer whose
// only reader is another bf16 layer (the FFN's hidden activations), which saves a pass.
void linear_packed_bf16_to_bf16(uint16_t* out, int ldo, const uint16_t* in, int ldi, int R,
                                const PackedLinearBf16& layer, const Epilogue& epilogue = {});

}  // namespace dice
