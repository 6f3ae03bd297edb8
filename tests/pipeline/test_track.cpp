// The assignment solver against brute force, and the tracker on synthetic
// sequences of scans with misses, picks and new caps.
#include "capwatch/pipeline/assignment.h"
#include "capwatch/pipeline/track.h"

#include <catch2/catch.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <functional>
#include <random>
#include <set>

using namespace capwatch::pipeline;

namespace {

// Best total weight by trying every matching (small problems only).
double brute_force(int left, int right, const std::vector<WeightedEdge>& edges) {
    std::vector<std::vector<double>> w(static_cast<size_t>(left), std::vector<double>(static_cast<size_t>(right), 0.0));
    for (const auto& e : edges)
        w[static_cast<size_t>(e.left)][static_cast<size_t>(e.right)] =
            std::max(w[static_cast<size_t>(e.left)][static_cast<size_t>(e.right)], e.weight);
    std::vector<char> used(static_cast<size_t>(right), 0);
    std::function<double(int)> best = [&](int i) -> double {
        if (i == left)
            return 0.0;
        double b = best(i + 1); // leave i unmatched
        for (int j = 0; j < right; ++j)
            if (!used[static_cast<size_t>(j)] && w[static_cast<size_t>(i)][static_cast<size_t>(j)] > 0) {
                used[static_cast<size_t>(j)] = 1;
                b = std::max(b, w[static_cast<size_t>(i)][static_cast<size_t>(j)] + best(i + 1));
                used[static_cast<size_t>(j)] = 0;
            }
        return b;
    };
    return best(0);
}

} // namespace

TEST_CASE("max-weight matching equals brute force on random sparse problems", "[track][assignment]") {
    std::mt19937 rng(12345);
    for (int trial = 0; trial < 400; ++trial) {
        const int left = 1 + static_cast<int>(rng() % 7), right = 1 + static_cast<int>(rng() % 7);
        std::vector<WeightedEdge> edges;
        std::uniform_real_distribution<double> weight(0.01, 1.0);
        for (int i = 0; i < left; ++i)
            for (int j = 0; j < right; ++j)
                if (rng() % 100 < 45)
                    edges.push_back({i, j, weight(rng)});
        const auto m = max_weight_matching(left, right, edges);
        // One-to-one, on edges only.
        std::vector<char> l(static_cast<size_t>(left), 0), r(static_cast<size_t>(right), 0);
        double total = 0;
        for (const auto& [a, b] : m) {
            REQUIRE_FALSE(l[static_cast<size_t>(a)]);
            REQUIRE_FALSE(r[static_cast<size_t>(b)]);
            l[static_cast<size_t>(a)] = r[static_cast<size_t>(b)] = 1;
            double w = 0;
            for (const auto& e : edges)
                if (e.left == a && e.right == b)
                    w = std::max(w, e.weight);
            REQUIRE(w > 0);
            total += w;
        }
        INFO("trial " << trial);
        CHECK(total == Approx(brute_force(left, right, edges)).margin(1e-9));
    }
    CHECK(max_weight_matching(3, 0, {}).empty());
    CHECK(max_weight_matching(2, 2, {{0, 5, 1.0}, {-1, 0, 1.0}}).empty()); // out of range: ignored
}

namespace {

struct Cap {
    double x, y, d;
};

// One scan: discs on a 1 mm raster, measured as the segmenter would.
std::pair<cv::Mat, std::vector<CapMeasurement>> scan_of(const std::vector<Cap>& caps) {
    cv::Mat labels = cv::Mat::zeros(400, 400, CV_32S);
    std::vector<CapMeasurement> m;
    for (size_t i = 0; i < caps.size(); ++i) {
        cv::circle(labels, {static_cast<int>(caps[i].x), static_cast<int>(caps[i].y)},
                   static_cast<int>(caps[i].d / 2), cv::Scalar(static_cast<int>(i) + 1), cv::FILLED);
        CapMeasurement c;
        c.label = static_cast<int>(i) + 1;
        c.area_px = 1;
        c.x_mm = caps[i].x;
        c.y_mm = caps[i].y;
        c.diameter_mm = caps[i].d;
        m.push_back(c);
    }
    return {labels, m};
}

int id_at(const TrackUpdate& u, int label) { return u.id_of_label[static_cast<size_t>(label)]; }

bool has_event(const TrackUpdate& u, int id, TrackEventKind kind) {
    return std::any_of(u.events.begin(), u.events.end(), [&](const TrackEvent& e) { return e.id == id && e.kind == kind; });
}

} // namespace

TEST_CASE("bed tracker: ids follow caps as they grow, a missed cap is re-claimed", "[track]") {
    Tracker t;
    std::vector<Cap> bed = {{50, 50, 20}, {120, 60, 30}, {200, 200, 38}, {300, 100, 14}};
    auto [l1, c1] = scan_of(bed);
    const TrackUpdate u1 = t.update(l1, c1);
    const int a = id_at(u1, 1), b = id_at(u1, 2), c = id_at(u1, 3), d = id_at(u1, 4);
    CHECK(std::set<int>{a, b, c, d}.size() == 4);
    CHECK(has_event(u1, a, TrackEventKind::Appeared));

    // They grow and the centres wobble by a millimetre; the order changes.
    std::vector<Cap> grown = {{301, 100, 16}, {51, 49, 22}, {199, 201, 39}, {121, 61, 32}};
    auto [l2, c2] = scan_of(grown);
    const TrackUpdate u2 = t.update(l2, c2);
    CHECK(id_at(u2, 1) == d);
    CHECK(id_at(u2, 2) == a);
    CHECK(id_at(u2, 3) == c);
    CHECK(id_at(u2, 4) == b);

    // One scan misses the small cap at 50,50 (under picking size): missing, not harvested ...
    std::vector<Cap> missed = {{301, 100, 17}, {199, 201, 40}, {121, 61, 33}};
    auto [l3, c3] = scan_of(missed);
    const TrackUpdate u3 = t.update(l3, c3);
    CHECK(has_event(u3, a, TrackEventKind::Missing));
    CHECK_FALSE(has_event(u3, a, TrackEventKind::Harvested));
    // ... and it comes back with its own id.
    auto [l4, c4] = scan_of(grown);
    const TrackUpdate u4 = t.update(l4, c4);
    CHECK(id_at(u4, 2) == a);
    CHECK(has_event(u4, a, TrackEventKind::Refound));
}

TEST_CASE("bed tracker: a picked cap is harvested at once, a new pin gets a new id", "[track]") {
    Tracker t;
    std::vector<Cap> bed = {{50, 50, 20}, {120, 60, 30}, {200, 200, 42}, {300, 100, 14}};
    auto [l1, c1] = scan_of(bed);
    const TrackUpdate u1 = t.update(l1, c1);
    const int big = id_at(u1, 3);
    // The 42 mm cap is picked; its neighbours stay; a pin appears where it stood.
    std::vector<Cap> after = {{50, 50, 21}, {120, 60, 31}, {300, 100, 15}, {205, 195, 10}};
    auto [l2, c2] = scan_of(after);
    const TrackUpdate u2 = t.update(l2, c2);
    CHECK(has_event(u2, big, TrackEventKind::Harvested));
    // A 10 mm pin is not the 42 mm cap shrunk: a new mushroom.
    CHECK(id_at(u2, 4) != big);
    CHECK(id_at(u2, 4) >= t.next_id() - 1);
    CHECK(has_event(u2, id_at(u2, 4), TrackEventKind::Appeared));
}

TEST_CASE("bed tracker: caps that vanish together with their neighbours are missing, not picked", "[track]") {
    Tracker t;
    std::vector<Cap> bed = {{50, 50, 40}, {95, 50, 40}, {140, 50, 40}, {300, 300, 40}};
    auto [l1, c1] = scan_of(bed);
    const TrackUpdate u1 = t.update(l1, c1);
    // A dark frame loses the three neighbours at once.
    auto [l2, c2] = scan_of({{300, 300, 40}});
    const TrackUpdate u2 = t.update(l2, c2);
    for (int label = 1; label <= 3; ++label) {
        CHECK(has_event(u2, id_at(u1, label), TrackEventKind::Missing));
        CHECK_FALSE(has_event(u2, id_at(u1, label), TrackEventKind::Harvested));
    }
    // A track missing longer than max_missed_scans ends as lost.
    TrackConfig short_memory;
    short_memory.max_missed_scans = 1;
    Tracker s(short_memory);
    s.update(l1, c1);
    auto [l3, c3] = scan_of({{50, 50, 20}}); // too small to be the 40 mm cap
    s.update(l3, c3);
    const TrackUpdate gone = s.update(l3, c3);
    CHECK(std::count_if(gone.events.begin(), gone.events.end(),
                        [](const TrackEvent& e) { return e.kind == TrackEventKind::Lost; }) >= 2);
}

TEST_CASE("paper tracker: IoU and Hungarian keep ids, and a single miss breaks the track", "[track]") {
    TrackConfig paper;
    paper.method = TrackMethod::IouHungarian;
    Tracker t(paper);
    std::vector<Cap> bed = {{50, 50, 20}, {120, 60, 30}};
    auto [l1, c1] = scan_of(bed);
    const TrackUpdate u1 = t.update(l1, c1);
    auto [l2, c2] = scan_of({{121, 60, 31}, {50, 51, 21}});
    const TrackUpdate u2 = t.update(l2, c2);
    CHECK(id_at(u2, 1) == id_at(u1, 2));
    CHECK(id_at(u2, 2) == id_at(u1, 1));
    auto [l3, c3] = scan_of({{121, 60, 31}});
    t.update(l3, c3);
    auto [l4, c4] = scan_of({{121, 60, 31}, {50, 51, 21}});
    const TrackUpdate u4 = t.update(l4, c4);
    CHECK(id_at(u4, 2) != id_at(u1, 1)); // the paper's weakness the bed tracker fixes
    CHECK(id_at(u4, 1) == id_at(u1, 2));
}

TEST_CASE("bed tracker: a track is established once it was found in two scans", "[track]") {
    Tracker t;
    CHECK(t.previous_established().empty()); // no scan yet
    auto [l1, c1] = scan_of({{50, 50, 20}, {120, 60, 30}});
    t.update(l1, c1);
    // After one scan nothing is established yet.
    std::vector<char> e = t.previous_established();
    REQUIRE(e.size() == 3);
    CHECK_FALSE(e[1]);
    CHECK_FALSE(e[2]);
    // The same two and a new pin: the two are, the pin is not.
    auto [l2, c2] = scan_of({{50, 50, 21}, {300, 300, 10}, {120, 60, 31}});
    t.update(l2, c2);
    e = t.previous_established();
    REQUIRE(e.size() == 4);
    CHECK(e[1]);
    CHECK_FALSE(e[2]);
    CHECK(e[3]);
    CHECK(t.previous_labels().at<int>(300, 300) == 2);
}
