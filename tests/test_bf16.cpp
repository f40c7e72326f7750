// --precision bf16: the rounding, the BF16 GEMM against references that round the same way
// (tight) and that do not (loose), the whole denoiser against fp32, and the fallback to fp32,
// which the DICE_DISABLE_BF16 switch makes testable on a CPU that has BF16.
#include <catch2/catch.hpp>
#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include "core/base/precision.h"
#include "core/base/rng.h"
#include "core/model/model.h"
#include "core/model/nn_bf16.h"

using namespace dice;

namespace {

std::vector<float> randn(size_t n, uint64_t stream, float scale = 1.0f) {
  std::vector<float> v(n);
  normal_fill(v.data(), n, 7, stream);
  for (float& x : v) x *= scale;
  return v;
}

float bf16_round(float v) { return bf16_to_float(float_to_bf16(v)); }

uint32_t bits(float v) {
  uint32_t u;
  std::memcpy(&u, &v, sizeof u);
  return u;
}

float from_bits(uint32_t u) {
  float v;
  std::memcpy(&v, &u, sizeof v);
  return v;
}

// Restores the switch whatever a case does.
struct Bf16Disabled {
  Bf16Disabled() { set_bf16_disabled(true); }
  ~Bf16Disabled() { set_bf16_disabled(false); }
};

}  // namespace

TEST_CASE("float_to_bf16 rounds to nearest even and keeps NaN and infinity") {
  CHECK(float_to_bf16(1.0f) == 0x3F80);
  CHECK(float_to_bf16(-2.0f) == 0xC000);
  // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1).
  CHECK(float_to_bf16(from_bits(0x3F808000u)) == 0x3F80);
  // 1 + 3·2^-8 lies halfway between 1 + 2^-7 (odd) and 1 + 2^-6: up to the even one.
  CHECK(float_to_bf16(from_bits(0x3F818000u)) == 0x3F82);
  CHECK(float_to_bf16(from_bits(0x3F808001u)) == 0x3F81);  // just above half: up
  CHECK(float_to_bf16(std::numeric_limits<float>::infinity()) == 0x7F80);
  CHECK(float_to_bf16(std::numeric_limits<float>::max()) == 0x7F80);  // rounds up to inf
  const uint16_t nan = float_to_bf16(std::numeric_limits<float>::quiet_NaN());
  CHECK(std::isnan(bf16_to_float(nan)));
  // A signalling NaN whose payload sits only in the low bits must not round to infinity.
  CHECK(std::isnan(bf16_to_float(float_to_bf16(from_bits(0x7F800001u)))));
  for (float v : {0.0f, 1.5f, -3.25f, std::ldexp(1.0f, -100), 61440.0f}) CHECK(bf16_round(v) == v);
  CHECK(std::abs(bf16_round(0.1f) - 0.1f) <= 0.1f * std::ldexp(1.0f, -9));
}

TEST_CASE("to_bf16_rows rounds as float_to_bf16 and pads odd widths with zero") {
  for (int I : {1, 2, 15, 16, 17, 31, 32, 33, 100, 129}) {
    const int R = 3, W = bf16_row_width(I), ldo = W + 4, ldi = I + 5;
    std::vector<float> in = randn(static_cast<size_t>(R) * ldi, I, 3.0f);
    in[1] = from_bits(0x3F808000u);  // a tie
    std::vector<uint16_t> out(static_cast<size_t>(R) * ldo, 0xABCD);
    to_bf16_rows(out.data(), ldo, in.data(), ldi, R, I);
    for (int r = 0; r < R; ++r) {
      INFO("I " << I << " row " << r);
      for (int c = 0; c < I; ++c) REQUIRE(out[r * ldo + c] == float_to_bf16(in[r * ldi + c]));
      if (I % 2) REQUIRE(out[r * ldo + I] == 0);
      for (int c = W; c < ldo; ++c) REQUIRE(out[r * ldo + c] == 0xABCD);  // stride left alone
    }
  }
}

TEST_CASE("linear_packed_bf16 matches fp32 on bf16-rounded inputs tightly and fp32 loosely") {
  if (!bf16_available()) {
    WARN("no AVX512-BF16 on this CPU: the BF16 GEMM is not exercised");
    return;
  }
  const int R = 13;  // past one 12-row block
  for (int I : {1, 2, 7, 33, 128, 517})
    for (int O : {1, 2, 31, 33, 64, 70}) {
      const auto w = randn(static_cast<size_t>(O) * I, 1, 1.0f / std::sqrt(float(I)));
      const auto b = randn(O, 2, 0.1f), scale = randn(O, 3), shift = randn(O, 4);
      const int ldi = bf16_row_width(I) + 2, ldo = O + 3, ldr = O + 1;
      const auto x = randn(static_cast<size_t>(R) * I, 5);
      const auto res = randn(static_cast<size_t>(R) * ldr, 6);
      std::vector<uint16_t> xb(static_cast<size_t>(R) * ldi);
      to_bf16_rows(xb.data(), ldi, x.data(), I, R, I);
      const PackedLinearBf16 layer = pack_linear_bf16(w.data(), b.data(), I, O);
      for (int variant = 0; variant < 2; ++variant) {
        Epilogue ep;
        if (variant) {
          ep.col_scale = scale.data();
          ep.col_shift = shift.data();
          ep.residual = res.data();
          ep.ldr = ldr;
          ep.relu = true;
        }
        std::vector<float> out(static_cast<size_t>(R) * ldo, -7.0f);
        linear_packed_bf16(out.data(), ldo, xb.data(), ldi, R, layer, ep);
        for (int r = 0; r < R; ++r)
          for (int o = 0; o < O; ++o) {
            // In double: the same bf16 operands (tight), and the unrounded ones (loose). The
            // bounds scale with Σ|x·w|, what fp32 sums and bf16 rounding errors grow with.
            double rounded = b[o], exact = b[o], size = std::abs(b[o]);
            for (int i = 0; i < I; ++i) {
              rounded += double(bf16_round(x[r * I + i])) * bf16_round(w[o * I + i]);
              exact += double(x[r * I + i]) * w[o * I + i];
              size += std::abs(double(x[r * I + i]) * w[o * I + i]);
            }
            auto finish = [&](double v) {
              if (!variant) return v;
              v = v * scale[o] + shift[o] + res[r * ldr + o];
              return std::max(v, 0.0);
            };
            const double mag = variant ? size * std::abs(scale[o]) + 1 : size + 1e-3;
            const double got = out[r * ldo + o];
            INFO("I " << I << " O " << O << " variant " << variant << " r " << r << " o " << o);
            REQUIRE(std::abs(got - finish(rounded)) <= 2e-6 * mag + 1e-6);
            REQUIRE(std::abs(got - finish(exact)) <= 1e-2 * mag);
          }
        for (int r = 0; r < R; ++r)
          for (int o = O; o < ldo; ++o) REQUIRE(out[r * ldo + o] == -7.0f);  // stride left alone

        // The bf16-output variant is the fp32 result rounded, with the pair's zero pad.
        const int Ob = bf16_row_width(O);
        std::vector<uint16_t> outb(static_cast<size_t>(R) * (Ob + 2), 0xABCD);
        linear_packed_bf16_to_bf16(outb.data(), Ob + 2, xb.data(), ldi, R, layer, ep);
        for (int r = 0; r < R; ++r) {
          for (int o = 0; o < O; ++o)
            REQUIRE(outb[r * (Ob + 2) + o] == float_to_bf16(out[r * ldo + o]));
          if (O % 2) REQUIRE(outb[r * (Ob + 2) + O] == 0);
          REQUIRE(outb[r * (Ob + 2) + Ob] == 0xABCD);
        }
      }
    }
}

TEST_CASE("linear_packed_bf16 gives each row the same bits whatever the other rows are") {
  if (!bf16_available()) return;
  const int R = 29, I = 130, O = 70, W = bf16_row_width(I);
  const auto w = randn(static_cast<size_t>(O) * I, 11, 0.1f),
             x = randn(static_cast<size_t>(R) * I, 12);
  std::vector<uint16_t> xb(static_cast<size_t>(R) * W);
  to_bf16_rows(xb.data(), W, x.data(), I, R, I);
  const PackedLinearBf16 layer = pack_linear_bf16(w.data(), nullptr, I, O);
  std::vector<float> all(static_cast<size_t>(R) * O), one(O);
  linear_packed_bf16(all.data(), O, xb.data(), W, R, layer);
  for (int r = 0; r < R; ++r) {
    linear_packed_bf16(one.data(), O, xb.data() + r * W, W, 1, layer);
    for (int o = 0; o < O; ++o) REQUIRE(bits(one[o]) == bits(all[r * O + o]));
  }
}

TEST_CASE("the bf16 denoiser's ε̂ is within 1 % relative RMS of fp32 at the paper's size") {
  const DiceModel model = DiceModel::random(ModelConfig::paper(), 3);
  const ModelConfig& c = model.config();
  const int M = 23, n = M * c.T_f * 2;  // 3 tiles, the last one partial
  const auto y = randn(n, 21), context = randn(c.d_context, 22);
  std::vector<float> fp32(n), bf16(n), bf16_2(n);
  for (int eta : {1, 100, 200}) {
    model.denoise(y.data(), M, eta, context.data(), fp32.data(), 1, Precision::fp32);
    model.denoise(y.data(), M, eta, context.data(), bf16.data(), 1, Precision::bf16);
    double sq = 0, sq_diff = 0;
    for (int i = 0; i < n; ++i) {
      sq += double(fp32[i]) * fp32[i];
      sq_diff += (double(bf16[i]) - fp32[i]) * (double(bf16[i]) - fp32[i]);
    }
    const double rel = std::sqrt(sq_diff / sq);
    INFO("η " << eta << ": relative RMS error " << rel);
    CHECK(rel < 0.01);  // 0.12–0.13 % measured with these weights
    if (bf16_available()) {
      CHECK(rel > 0);  // it did run in bf16
      model.denoise(y.data(), M, eta, context.data(), bf16_2.data(), 2, Precision::bf16);
      CHECK(bf16_2 == bf16);  // tiles: independent of the thread count, as fp32
    } else {
      CHECK(bf16 == fp32);
    }
  }
}

TEST_CASE("with BF16 switched off, bf16 falls back to exactly fp32 and says so") {
  const DiceModel model = DiceModel::random(ModelConfig::tiny(), 4);
  const ModelConfig& c = model.config();
  const int M = 12, n = M * c.T_f * 2;
  const auto y = randn(n, 31), context = randn(c.d_context, 32);
  std::vector<float> fp32(n), bf16(n);
  model.denoise(y.data(), M, 50, context.data(), fp32.data(), 1, Precision::fp32);
  {
    const Bf16Disabled off;
    CHECK(!bf16_available());
    CHECK(effective_precision(Precision::bf16) == Precision::fp32);
    CHECK(effective_precision(Precision::fp32) == Precision::fp32);
    const std::string note = precision_fallback_note(Precision::bf16);
    CHECK(note.find("falls back to fp32") != std::string::npos);
    CHECK(note.find('\n') == std::string::npos);
    CHECK(precision_fallback_note(Precision::fp32).empty());
    model.denoise(y.data(), M, 50, context.data(), bf16.data(), 1, Precision::bf16);
    CHECK(bf16 == fp32);
  }
  CHECK(bf16_available() == cpu_has_avx512_bf16());
  CHECK(precision_fallback_note(Precision::bf16).empty() == cpu_has_avx512_bf16());
}

TEST_CASE("parse_precision accepts fp32 and bf16 and names the flag otherwise") {
  CHECK(parse_precision("fp32") == Precision::fp32);
  CHECK(parse_precision("bf16") == Precision::bf16);
  CHECK(std::string(precision_name(Precision::bf16)) == "bf16");
  for (const char* bad : {"", "fp16", "BF16", "bf16 "}) {
    try {
      parse_precision(bad);
      FAIL("accepted '" << bad << "'");
    } catch (const Error& e) {
      const std::string m = e.what();
      CHECK(m.find("--precision") == 0);
      CHECK(m.find("fp32, bf16") != std::string::npos);
    }
  }
}
