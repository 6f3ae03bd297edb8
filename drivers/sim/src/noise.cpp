#include "capwatch/sim/noise.h"

namespace capwatch::sim {

int Rng::poisson(double mean) {
    const double limit = std::exp(-mean);
    double p = uniform();
    int k = 0;
    while (p > limit && k < 10000) {
        p *= uniform();
        ++k;
    }
    return k;
}

namespace {
float lattice(int64_t ix, int64_t iy, uint64_t seed) {
    const uint64_t h = mix64(seed, static_cast<uint64_t>(ix) * 0x1F1F1F1Full ^ static_cast<uint64_t>(iy));
    return static_cast<float>(static_cast<double>(h >> 11) * 0x1.0p-52 - 1.0);
}
float smooth(float t) { return t * t * (3.0f - 2.0f * t); }
} // namespace

float value_noise(double x, double y, uint64_t seed) {
    const double fx = std::floor(x), fy = std::floor(y);
    const auto ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
    const float tx = smooth(static_cast<float>(x - fx)), ty = smooth(static_cast<float>(y - fy));
    const float a = lattice(ix, iy, seed), b = lattice(ix + 1, iy, seed);
    const float c = lattice(ix, iy + 1, seed), d = lattice(ix + 1, iy + 1, seed);
    return (a + (b - a) * tx) + ((c + (d - c) * tx) - (a + (b - a) * tx)) * ty;
}

float fbm(double x, double y, int octaves, uint64_t seed) {
    float sum = 0.0f, amp = 0.5f, norm = 0.0f;
    for (int o = 0; o < octaves; ++o) {
        sum += amp * value_noise(x, y, mix64(seed, static_cast<uint64_t>(o)));
        norm += amp;
        x = x * 2.03 + 17.1;
        y = y * 2.03 - 9.7;
        amp *= 0.5f;
    }
    return sum / norm;
}

} // namespace capwatch::sim
