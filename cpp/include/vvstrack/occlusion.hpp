// Which points a model's own links hide from the camera: segments cast against each link's triangles,
// through a bounding-volume hierarchy built once per link in its own frame.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

#include "vvstrack/core.hpp"

namespace vvstrack {

/// The links' surfaces, each a bounding-volume hierarchy over its triangles in its link frame. A query
/// moves the segments into each link's frame instead of the triangles into the camera's, so its cost
/// grows with the logarithm of a mesh's size, not with it.
class Occluders {
 public:
  /// ``links``: per link, its triangles (T, 9) in the link frame, each row the three vertices x y z.
  explicit Occluders(const std::vector<RowMatrix>& links);

  /// For points (m, 3) in the camera frame, true where the segment from the point to the camera's centre
  /// crosses a surface farther than ``margin`` [m] from the point. ``placements`` (L, 12): each link's
  /// rotation (row-major) then translation in the camera frame; ``used`` (L): the links that count.
  void hidden(const RowMatrix& points, const RowMatrix& placements, const Mask& used, double margin,
              Mask& out) const;

  int n_links() const { return static_cast<int>(trees_.size()); }
  /// Triangles of a link (its row count in the constructor).
  int n_triangles(int link) const { return static_cast<int>(trees_[link].triangles.size()); }

 private:
  struct Triangle {
    Vec3 v0, e1, e2;
  };
  struct Node {
    Eigen::AlignedBox3d box;
    int left = -1, right = -1;  ///< children (-1 for a leaf)
    int first = 0, count = 0;   ///< a leaf's triangles
  };
  struct Tree {
    std::vector<Triangle> triangles;
    std::vector<Node> nodes;
  };

  static Tree build(const RowMatrix& triangles);
  static bool blocked(const Tree& tree, const Vec3& origin, const Vec3& direction, double t_min, double t_max);
  std::vector<Tree> trees_;
};

}  // namespace vvstrack
