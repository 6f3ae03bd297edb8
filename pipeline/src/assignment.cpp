#include "capwatch/pipeline/assignment.h"

#include <algorithm>
#include <limits>
#include <map>
#include <numeric>

namespace capwatch::pipeline {
namespace {

// Min-cost assignment of every row to a distinct column of a dense n x m
// cost matrix (n <= m), by shortest augmenting paths with potentials.
// Returns the column of each row.
std::vector<int> hungarian(const std::vector<std::vector<double>>& cost, int n, int m) {
    const double inf = std::numeric_limits<double>::infinity();
    std::vector<double> u(static_cast<size_t>(n) + 1, 0.0), v(static_cast<size_t>(m) + 1, 0.0);
    std::vector<int> p(static_cast<size_t>(m) + 1, 0), way(static_cast<size_t>(m) + 1, 0);
    for (int i = 1; i <= n; ++i) {
        p[0] = i;
        int j0 = 0;
        std::vector<double> minv(static_cast<size_t>(m) + 1, inf);
        std::vector<char> used(static_cast<size_t>(m) + 1, 0);
        do {
            used[static_cast<size_t>(j0)] = 1;
            const int i0 = p[static_cast<size_t>(j0)];
            double delta = inf;
            int j1 = 0;
            for (int j = 1; j <= m; ++j) {
                if (used[static_cast<size_t>(j)])
                    continue;
                const double cur = cost[static_cast<size_t>(i0 - 1)][static_cast<size_t>(j - 1)] -
                                   u[static_cast<size_t>(i0)] - v[static_cast<size_t>(j)];
                if (cur < minv[static_cast<size_t>(j)]) {
                    minv[static_cast<size_t>(j)] = cur;
                    way[static_cast<size_t>(j)] = j0;
                }
                if (minv[static_cast<size_t>(j)] < delta) {
                    delta = minv[static_cast<size_t>(j)];
                    j1 = j;
                }
            }
            for (int j = 0; j <= m; ++j) {
                if (used[static_cast<size_t>(j)]) {
                    u[static_cast<size_t>(p[static_cast<size_t>(j)])] += delta;
                    v[static_cast<size_t>(j)] -= delta;
                } else {
                    minv[static_cast<size_t>(j)] -= delta;
                }
            }
            j0 = j1;
        } while (p[static_cast<size_t>(j0)] != 0);
        do {
            const int j1 = way[static_cast<size_t>(j0)];
            p[static_cast<size_t>(j0)] = p[static_cast<size_t>(j1)];
            j0 = j1;
        } while (j0);
    }
    std::vector<int> column(static_cast<size_t>(n), -1);
    for (int j = 1; j <= m; ++j)
        if (p[static_cast<size_t>(j)])
            column[static_cast<size_t>(p[static_cast<size_t>(j)] - 1)] = j - 1;
    return column;
}

int find(std::vector<int>& parent, int a) {
    while (parent[static_cast<size_t>(a)] != a)
        a = parent[static_cast<size_t>(a)] = parent[static_cast<size_t>(parent[static_cast<size_t>(a)])];
    return a;
}

} // namespace

std::vector<std::pair<int, int>> max_weight_matching(int left_count, int right_count,
                                                     const std::vector<WeightedEdge>& edges) {
    std::vector<std::pair<int, int>> out;
    if (left_count <= 0 || right_count <= 0 || edges.empty())
        return out;
    // Components over left nodes 0..L-1 and right nodes L..L+R-1.
    std::vector<int> parent(static_cast<size_t>(left_count + right_count));
    std::iota(parent.begin(), parent.end(), 0);
    std::map<std::pair<int, int>, double> weight;
    for (const WeightedEdge& e : edges) {
        if (e.left < 0 || e.left >= left_count || e.right < 0 || e.right >= right_count || !(e.weight > 0))
            continue;
        auto [it, fresh] = weight.try_emplace({e.left, e.right}, e.weight);
        if (!fresh)
            it->second = std::max(it->second, e.weight);
        const int a = find(parent, e.left), b = find(parent, left_count + e.right);
        if (a != b)
            parent[static_cast<size_t>(a)] = b;
    }
    std::map<int, std::pair<std::vector<int>, std::vector<int>>> components;
    for (const auto& [pair, w] : weight) {
        auto& comp = components[find(parent, pair.first)];
        comp.first.push_back(pair.first);
        comp.second.push_back(pair.second);
    }
    for (auto& [root, comp] : components) {
        auto& lefts = comp.first;
        auto& rights = comp.second;
        std::sort(lefts.begin(), lefts.end());
        lefts.erase(std::unique(lefts.begin(), lefts.end()), lefts.end());
        std::sort(rights.begin(), rights.end());
        rights.erase(std::unique(rights.begin(), rights.end()), rights.end());
        // Rows are the smaller side; a missing edge costs 0 (= unmatched).
        const bool rows_left = lefts.size() <= rights.size();
        const auto& rows = rows_left ? lefts : rights;
        const auto& cols = rows_left ? rights : lefts;
        const int n = static_cast<int>(rows.size()), m = static_cast<int>(cols.size());
        std::vector<std::vector<double>> cost(rows.size(), std::vector<double>(cols.size(), 0.0));
        for (int i = 0; i < n; ++i)
            for (int j = 0; j < m; ++j) {
                const auto key = rows_left ? std::make_pair(rows[static_cast<size_t>(i)], cols[static_cast<size_t>(j)])
                                           : std::make_pair(cols[static_cast<size_t>(j)], rows[static_cast<size_t>(i)]);
                const auto it = weight.find(key);
                if (it != weight.end())
                    cost[static_cast<size_t>(i)][static_cast<size_t>(j)] = -it->second;
            }
        const std::vector<int> column = hungarian(cost, n, m);
        for (int i = 0; i < n; ++i) {
            const int j = column[static_cast<size_t>(i)];
            if (j < 0 || cost[static_cast<size_t>(i)][static_cast<size_t>(j)] >= 0.0)
                continue; // assigned to a non-edge: unmatched
            const int l = rows_left ? rows[static_cast<size_t>(i)] : cols[static_cast<size_t>(j)];
            const int r = rows_left ? cols[static_cast<size_t>(j)] : rows[static_cast<size_t>(i)];
            out.emplace_back(l, r);
        }
    }
    std::sort(out.begin(), out.end());
    return out;
}

} // namespace capwatch::pipeline
