#pragma once
// A small z-buffer triangle rasterizer for the simulated camera: every
// surface of the bed is a triangle mesh in bed coordinates, projected through
// the pinhole of capture-format.md, so perspective, parallax, the sides of
// tall caps and occlusion come out as a real camera would see them.
// Hand-written: OpenCV has no z-buffer, and a GL context is not available on
// CI machines or inside the daemon.

#include <opencv2/core.hpp>

#include <cstdint>
#include <vector>

namespace capwatch::sim {

enum class SurfaceKind : uint8_t { None = 0, Casing = 1, Rim = 2, Floor = 3, CapTop = 4, CapSide = 5 };

constexpr int32_t surface_code(SurfaceKind kind, int id = 0) { return (int32_t(kind) << 24) | (id & 0xFFFFFF); }
constexpr SurfaceKind surface_kind(int32_t code) { return SurfaceKind(uint32_t(code) >> 24); }
constexpr int surface_id(int32_t code) { return code & 0xFFFFFF; }
// What the bed's depth is judged on: casing and caps, not rims or floor.
constexpr bool is_casing_or_cap(SurfaceKind kind) {
    return kind == SurfaceKind::Casing || kind == SurfaceKind::CapTop || kind == SurfaceKind::CapSide;
}

struct MeshVertex {
    float x, y, h;     // bed mm; h above the casing
    float nx, ny, nz;  // unit surface normal
};

struct Mesh {
    int32_t surface = 0;             // surface_code() of every triangle
    std::vector<MeshVertex> vertices;
    std::vector<uint32_t> indices;   // three per triangle
    float x_min = 0, x_max = 0, y_min = 0, y_max = 0, h_max = 0; // bounds, for view culling

    void update_bounds();
};

// Pinhole at (cam_x, cam_y) `height_mm` above the casing. Looking straight
// down, a bed point's camera coordinates are (x - cam_x, y - cam_y,
// height_mm - h); `rotation` turns them into those of a tilted camera
// (roll, pitch, yaw of the rig), whose third coordinate is the depth.
struct View {
    int width = 1280, height = 720;
    double fx = 693, fy = 693, cx = 639.5, cy = 359.5;
    double height_mm = 749.0;
    double cam_x = 0, cam_y = 0;
    cv::Matx33d rotation = cv::Matx33d::eye();
    // Whether any part of a mesh can project into the image.
    bool may_see(const Mesh& mesh) const;
};

struct GBuffer {
    cv::Mat1f z;        // depth along the optical axis, mm; +inf = nothing
    cv::Mat1i surface;  // surface_code of the visible surface
    cv::Mat3f world;    // bed point (x, y, h) seen by the pixel
    cv::Mat3f normal;

    void reset(int width, int height);
};

void rasterize(const Mesh& mesh, const View& view, GBuffer& gbuffer);

// Extra samples inside chosen pixels, so that their colour can be the mean
// over the pixel's area, as a sensor's pixel integrates it, and an edge
// between pixel centres is placed to a fraction of a pixel. Only pixels
// where an edge passes are chosen: the rest of the image is smooth at the
// pixel's scale, and its colour is the centre's.
struct PixelSamples {
    static constexpr int kPerPixel = 8;
    cv::Mat1i slot;                  // pixel -> its first sample's index / kPerPixel; -1: centre only
    cv::Mat1i chosen_sum;            // integral image of the chosen pixels: skips triangles that cover none
    std::vector<cv::Point> pixels;   // the chosen pixels, in slot order
    std::vector<cv::Point2f> offset; // per sample, from the pixel's centre, within +-0.5 px
    std::vector<float> z;            // per sample, as GBuffer's
    std::vector<int32_t> surface;
    std::vector<cv::Vec3f> world, normal;

    // Choose the pixels where `gbuffer` changes surface, depth or normal
    // from a neighbour, and lay samples in each: one in each eighth of the
    // pixel's width and one in each eighth of its height (N-rooks), at
    // random within it, so that the mean coverage of an edge is unbiased
    // at any phase. A pixel's samples are the same on every call, so
    // frames are reproducible.
    void choose(const GBuffer& gbuffer);
};

void rasterize_samples(const Mesh& mesh, const View& view, PixelSamples& samples);

// Camera-from-nadir rotation of a rig rolled about the rail's axis (bed y),
// pitched about bed x and yawed about the optical axis, in degrees.
cv::Matx33d rig_rotation(double roll_deg, double pitch_deg, double yaw_deg);

} // namespace capwatch::sim
