#include "vvstrack/occlusion.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <stdexcept>

namespace vvstrack {

namespace {

constexpr int kLeafSize = 4;

/// The ray parameter of a Moller-Trumbore hit (NaN for a miss), as the Python reference computes it.
double hit(const Vec3& v0, const Vec3& e1, const Vec3& e2, const Vec3& origin, const Vec3& direction) {
  const Vec3 p = direction.cross(e2);
  const double det = e1.dot(p);
  if (!(std::abs(det) > 1e-15)) return std::numeric_limits<double>::quiet_NaN();
  const double inverse = 1.0 / det;
  const Vec3 s = origin - v0;
  const double u = s.dot(p) * inverse;
  if (u < 0.0 || u > 1.0) return std::numeric_limits<double>::quiet_NaN();
  const Vec3 q = s.cross(e1);
  const double v = direction.dot(q) * inverse;
  if (v < 0.0 || u + v > 1.0) return std::numeric_limits<double>::quiet_NaN();
  return e2.dot(q) * inverse;
}

/// Whether the ray meets the box within [t_min, t_max] (slab test; inverse holds 1 / direction).
bool crosses(const Eigen::AlignedBox3d& box, const Vec3& origin, const Vec3& inverse, double t_min, double t_max) {
  for (int k = 0; k < 3; ++k) {
    double t0 = (box.min()[k] - origin[k]) * inverse[k];
    double t1 = (box.max()[k] - origin[k]) * inverse[k];
    if (std::isnan(t0) || std::isnan(t1)) {  // a ray along the slab's plane: inside it or not
      if (origin[k] < box.min()[k] || origin[k] > box.max()[k]) return false;
      continue;
    }
    if (t0 > t1) std::swap(t0, t1);
    t_min = std::max(t_min, t0);
    t_max = std::min(t_max, t1);
    if (t_min > t_max) return false;
  }
  return true;
}

}  // namespace

Occluders::Occluders(const std::vector<RowMatrix>& links) {
  trees_.reserve(links.size());
  for (const RowMatrix& triangles : links) {
    if (triangles.cols() != 9) throw std::invalid_argument("Occluders: triangles must be (T, 9)");
    trees_.push_back(build(triangles));
  }
}

Occluders::Tree Occluders::build(const RowMatrix& triangles) {
  Tree tree;
  const int n = static_cast<int>(triangles.rows());
  std::vector<Triangle> source(n);
  std::vector<Vec3> centroids(n);
  std::vector<Eigen::AlignedBox3d> boxes(n);
  for (int i = 0; i < n; ++i) {
    const Vec3 a = triangles.row(i).segment<3>(0).transpose(), b = triangles.row(i).segment<3>(3).transpose(),
               c = triangles.row(i).segment<3>(6).transpose();
    source[i] = {a, b - a, c - a};
    centroids[i] = (a + b + c) / 3.0;
    boxes[i] = Eigen::AlignedBox3d(a);
    boxes[i].extend(b).extend(c);
  }
  std::vector<int> order(n);
  std::iota(order.begin(), order.end(), 0);
  if (n == 0) return tree;
  // top-down, median split along the widest axis of the centroids; nodes in depth-first order
  struct Pending {
    int node, first, count;
  };
  std::vector<Pending> stack{{0, 0, n}};
  tree.nodes.emplace_back();
  while (!stack.empty()) {
    const Pending job = stack.back();
    stack.pop_back();
    Node& node = tree.nodes[job.node];
    node.box.setEmpty();
    Eigen::AlignedBox3d centre_box;
    centre_box.setEmpty();
    for (int i = job.first; i < job.first + job.count; ++i) {
      node.box.extend(boxes[order[i]]);
      centre_box.extend(centroids[order[i]]);
    }
    if (job.count <= kLeafSize) {
      node.first = job.first;
      node.count = job.count;
      continue;
    }
    int axis = 0;
    centre_box.sizes().maxCoeff(&axis);
    const int half = job.count / 2;
    std::nth_element(order.begin() + job.first, order.begin() + job.first + half, order.begin() + job.first + job.count,
                     [&](int a, int b) { return centroids[a][axis] < centroids[b][axis]; });
    const int left = static_cast<int>(tree.nodes.size());
    tree.nodes.emplace_back();
    tree.nodes.emplace_back();
    tree.nodes[job.node].left = left;  // ``node`` may have moved with the vector
    tree.nodes[job.node].right = left + 1;
    stack.push_back({left, job.first, half});
    stack.push_back({left + 1, job.first + half, job.count - half});
  }
  tree.triangles.resize(n);
  for (int i = 0; i < n; ++i) tree.triangles[i] = source[order[i]];
  return tree;
}

bool Occluders::blocked(const Tree& tree, const Vec3& origin, const Vec3& direction, double t_min, double t_max) {
  if (tree.nodes.empty()) return false;
  const Vec3 inverse = direction.cwiseInverse();
  int stack[64];
  int top = 0;
  stack[top++] = 0;
  while (top) {
    const Node& node = tree.nodes[stack[--top]];
    if (!crosses(node.box, origin, inverse, t_min, t_max)) continue;
    if (node.left < 0) {
      for (int i = node.first; i < node.first + node.count; ++i) {
        const Triangle& tri = tree.triangles[i];
        const double t = hit(tri.v0, tri.e1, tri.e2, origin, direction);
        if (t > t_min && t < t_max) return true;
      }
      continue;
    }
    if (top + 2 > 64) throw std::runtime_error("Occluders: hierarchy too deep");
    stack[top++] = node.left;
    stack[top++] = node.right;
  }
  return false;
}

void Occluders::hidden(const RowMatrix& points, const RowMatrix& placements, const Mask& used, double margin,
                       Mask& out) const {
  const int L = n_links();
  if (placements.rows() != L || placements.cols() != 12 || used.size() != L || points.cols() != 3)
    throw std::invalid_argument("Occluders.hidden: placements (L, 12), used (L) and points (m, 3) expected");
  const Eigen::Index m = points.rows();
  out.setConstant(m, false);
  for (int link = 0; link < L; ++link) {
    if (!used[link] || trees_[link].nodes.empty()) continue;
    Eigen::Matrix3d R;
    R << placements(link, 0), placements(link, 1), placements(link, 2), placements(link, 3), placements(link, 4),
        placements(link, 5), placements(link, 6), placements(link, 7), placements(link, 8);
    const Vec3 t(placements(link, 9), placements(link, 10), placements(link, 11));
    const Eigen::Matrix3d Rt = R.transpose();
    const Vec3 camera = -(Rt * t);  // the camera's centre in the link frame
    for (Eigen::Index i = 0; i < m; ++i) {
      if (out[i]) continue;
      const Vec3 point = points.row(i).transpose();
      const double length = point.norm();
      if (!(length > 0.0)) continue;
      const Vec3 origin = Rt * (point - t);
      const Vec3 direction = (camera - origin) / length;
      out[i] = blocked(trees_[link], origin, direction, margin, length);
    }
  }
}

}  // namespace vvstrack
