#pragma once
// Deterministic randomness for the simulator. Hand-written on purpose: the
// standard library's distributions differ between implementations, and a
// capture set must be identical for a seed on the laptop, in CI and on the
// Jetson.

#include <cmath>
#include <cstdint>

namespace capwatch::sim {

constexpr uint64_t mix64(uint64_t x) {
    x += 0x9E3779B97F4A7C15ull;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
    return x ^ (x >> 31);
}

constexpr uint64_t mix64(uint64_t a, uint64_t b) { return mix64(a ^ mix64(b)); }

// splitmix64 stream with uniform and normal draws.
class Rng {
public:
    explicit Rng(uint64_t seed) : m_state(seed) {}
    uint64_t next() { return mix64(m_state++); }
    double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
    double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
    double normal() {
        const double u1 = uniform() + 0x1.0p-54;
        const double u2 = uniform();
        return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
    }
    double normal(double mean, double sd) { return mean + sd * normal(); }
    // Poisson draw by inversion; fine for the small means the simulator uses.
    int poisson(double mean);

private:
    uint64_t m_state;
};

// Smooth value noise in [-1, 1] on a unit lattice, and its fractal sum.
float value_noise(double x, double y, uint64_t seed);
float fbm(double x, double y, int octaves, uint64_t seed);

} // namespace capwatch::sim
