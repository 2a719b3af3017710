// Products and inverses of the estimator's small matrices (a few rows per marker, 6 + n columns).
// At these sizes Eigen's blocked kernels (packing, cache blocking) cost more than the arithmetic:
// plain loops over the row-major storage are several times faster.
#pragma once

#include "vvstrack/core.hpp"

namespace vvstrack {

/// H = A^T A (k, k) of a row-major (r, k) matrix, by rank-one updates over its rows.
inline void gram(const RowMatrix& A, Eigen::MatrixXd& H) {
  const Eigen::Index r = A.rows(), k = A.cols();
  H.setZero(k, k);
  for (Eigen::Index i = 0; i < r; ++i) {
    const double* row = A.data() + i * k;
    for (Eigen::Index a = 0; a < k; ++a) {
      const double x = row[a];
      double* column = H.data() + a * k;  // column a of H (column-major), rows a..k
      for (Eigen::Index b = a; b < k; ++b) column[b] += x * row[b];
    }
  }
  for (Eigen::Index a = 0; a < k; ++a)
    for (Eigen::Index b = a + 1; b < k; ++b) H(a, b) = H(b, a);
}

/// (L L^T)^-1 from the Cholesky factor L (lower, k x k): L^-1 by forward substitution, then L^-T L^-1
/// (symmetric by construction). ``work`` is scratch.
inline void inverse_from_cholesky(const Eigen::MatrixXd& L, Eigen::MatrixXd& out, Eigen::MatrixXd& work) {
  const Eigen::Index k = L.rows();
  work.setZero(k, k);
  for (Eigen::Index c = 0; c < k; ++c) {
    work(c, c) = 1.0 / L(c, c);
    for (Eigen::Index r = c + 1; r < k; ++r) {
      double sum = 0.0;
      for (Eigen::Index j = c; j < r; ++j) sum += L(r, j) * work(j, c);
      work(r, c) = -sum / L(r, r);
    }
  }
  out.resize(k, k);
  for (Eigen::Index a = 0; a < k; ++a)
    for (Eigen::Index b = 0; b <= a; ++b) {
      double sum = 0.0;
      for (Eigen::Index j = a; j < k; ++j) sum += work(j, a) * work(j, b);
      out(a, b) = out(b, a) = sum;
    }
}

}  // namespace vvstrack
