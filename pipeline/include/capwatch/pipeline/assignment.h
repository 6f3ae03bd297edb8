#pragma once
// Maximum-weight one-to-one assignment on a sparse bipartite graph.
//
// Hand-written: OpenCV has no assignment solver, and none of the project's
// libraries does. The graph is split into connected components (caps only
// compete with their neighbours), and each component is solved exactly by
// the Hungarian method with potentials (Kuhn-Munkres, O(n^3) in the
// component's size), so 300 caps cost microseconds, not a dense 300x300
// solve.

#include <utility>
#include <vector>

namespace capwatch::pipeline {

struct WeightedEdge {
    int left = 0;   // 0..left_count-1
    int right = 0;  // 0..right_count-1
    double weight = 0.0; // > 0; pairs without an edge cannot be matched
};

// Pairs (left, right) of a one-to-one matching maximising the total weight,
// using only the given edges. Duplicate edges keep their largest weight.
std::vector<std::pair<int, int>> max_weight_matching(int left_count, int right_count,
                                                     const std::vector<WeightedEdge>& edges);

} // namespace capwatch::pipeline
