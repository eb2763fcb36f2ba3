// A C++ stand-in for Open3D's TransformationEstimationPointToPlane::ComputeTransformation
// (Open3D 0.18, pipelines/registration/TransformationEstimation.cpp and
// utility/Eigen.cpp), used by benchmarks/suites/motor.py to estimate Open3D's per-step
// cost where `open3d` does not install. It follows Open3D's structure: a per-correspondence
// std::function filling J_r (6), r and the kernel weight w (a virtual call); the full 6 x 6
// J w J^T and J w r accumulated in one pass (ComputeJTJandJTr, here single-threaded); a 6 x 6
// LDL^T solve of JTJ x = -JTr (Eigen's ldlt without pivoting: cheaper than Eigen's); the
// 4 x 4 from Euler angles Z(x2) Y(x1) X(x0) and x[3:] (TransformVector6dToMatrix4d). The
// `with_transform` flag adds what Open3D's ICP loop does after each step:
// source.Transform(update) over every point. Plain C++ (no Eigen on this machine), compiled
// -O3 like the extension; it omits Open3D's Python binding and correspondence-vector
// conversion, so it is a lower bound of Open3D's per-step time.
//
// Build: c++ -O3 -std=c++17 -shared -fPIC open3d_point_to_plane_equivalent.cpp -o lib.so
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <functional>
#include <vector>

namespace {
struct Kernel {
  virtual ~Kernel() = default;
  virtual double Weight(double r) const = 0;
};
struct L2Loss final : Kernel {
  double Weight(double) const override { return 1.0; }
};

void step(const double* src, const double* dst, const double* nrm, std::int64_t n, const Kernel& k,
          double* T) {
  std::function<void(std::int64_t, double*, double&, double&)> f = [&](std::int64_t i, double* J, double& r,
                                                                         double& w) {
    const double* vs = src + 3 * i;
    const double* vt = dst + 3 * i;
    const double* nt = nrm + 3 * i;
    r = (vs[0] - vt[0]) * nt[0] + (vs[1] - vt[1]) * nt[1] + (vs[2] - vt[2]) * nt[2];
    w = k.Weight(r);
    J[0] = vs[1] * nt[2] - vs[2] * nt[1];
    J[1] = vs[2] * nt[0] - vs[0] * nt[2];
    J[2] = vs[0] * nt[1] - vs[1] * nt[0];
    J[3] = nt[0], J[4] = nt[1], J[5] = nt[2];
  };
  double JTJ[36] = {0}, JTr[6] = {0}, r2 = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    double J[6], r, w;
    f(i, J, r, w);
    double Jw[6];
    for (int a = 0; a < 6; ++a) Jw[a] = J[a] * w;
    for (int a = 0; a < 6; ++a)
      for (int b = 0; b < 6; ++b) JTJ[6 * a + b] += Jw[a] * J[b];
    for (int a = 0; a < 6; ++a) JTr[a] += Jw[a] * r;
    r2 += r * r;
  }
  // LDL^T of JTJ, solve JTJ x = -JTr
  double L[36] = {0}, D[6], x[6], y[6];
  for (int j = 0; j < 6; ++j) {
    double d = JTJ[7 * j];
    for (int k2 = 0; k2 < j; ++k2) d -= L[6 * j + k2] * L[6 * j + k2] * D[k2];
    D[j] = d;
    L[7 * j] = 1.0;
    for (int i = j + 1; i < 6; ++i) {
      double s = JTJ[6 * i + j];
      for (int k2 = 0; k2 < j; ++k2) s -= L[6 * i + k2] * L[6 * j + k2] * D[k2];
      L[6 * i + j] = s / d;
    }
  }
  for (int i = 0; i < 6; ++i) {
    double s = -JTr[i];
    for (int k2 = 0; k2 < i; ++k2) s -= L[6 * i + k2] * y[k2];
    y[i] = s;
  }
  for (int i = 5; i >= 0; --i) {
    double s = y[i] / D[i];
    for (int k2 = i + 1; k2 < 6; ++k2) s -= L[6 * k2 + i] * x[k2];
    x[i] = s;
  }
  const double ca = std::cos(x[0]), sa = std::sin(x[0]), cb = std::cos(x[1]), sb = std::sin(x[1]);
  const double cg = std::cos(x[2]), sg = std::sin(x[2]);
  const double R[9] = {cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa,
                       sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa,
                       -sb,     cb * sa,                cb * ca};
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) T[4 * i + j] = R[3 * i + j];
    T[4 * i + 3] = x[3 + i];
  }
  T[12] = T[13] = T[14] = 0.0, T[15] = 1.0;
  T[15] += r2 * 0.0;
}

void transform(double* pts, std::int64_t n, const double* T) {
  for (std::int64_t i = 0; i < n; ++i) {
    double* p = pts + 3 * i;
    const double a = p[0], b = p[1], c = p[2];
    p[0] = T[0] * a + T[1] * b + T[2] * c + T[3];
    p[1] = T[4] * a + T[5] * b + T[6] * c + T[7];
    p[2] = T[8] * a + T[9] * b + T[10] * c + T[11];
  }
}
}  // namespace

extern "C" {
// One step on (src, dst, normals) (n, 3); writes the 4 x 4 update into T (row-major).
void o3d_like_step(const double* src, const double* dst, const double* nrm, std::int64_t n, double* T) {
  L2Loss k;
  step(src, dst, nrm, n, k, T);
}

// k steps on fixed correspondences, the source transformed after each (Open3D's ICP loop
// without the correspondence search); the accumulated 4 x 4 into T.
void o3d_like_steps(const double* src, const double* dst, const double* nrm, std::int64_t n, int k, double* T) {
  L2Loss kern;
  std::vector<double> work(src, src + 3 * n);
  double U[16], A[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}, C[16];
  for (int s = 0; s < k; ++s) {
    step(work.data(), dst, nrm, n, kern, U);
    transform(work.data(), n, U);
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) {
        double v = 0;
        for (int m = 0; m < 4; ++m) v += U[4 * i + m] * A[4 * m + j];
        C[4 * i + j] = v;
      }
    std::copy(C, C + 16, A);
  }
  std::copy(A, A + 16, T);
}

// Median wall time (ns) of `reps` steps (each on a fresh copy of src when with_transform).
double o3d_like_time(const double* src, const double* dst, const double* nrm, std::int64_t n, int reps,
                     int with_transform) {
  L2Loss k;
  std::vector<double> work(src, src + 3 * n), times;
  double T[16];
  for (int r = 0; r < reps; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    step(work.data(), dst, nrm, n, k, T);
    if (with_transform) transform(work.data(), n, T);
    const auto t1 = std::chrono::steady_clock::now();
    times.push_back(std::chrono::duration<double, std::nano>(t1 - t0).count());
    if (with_transform) std::copy(src, src + 3 * n, work.begin());
  }
  std::nth_element(times.begin(), times.begin() + times.size() / 2, times.end());
  return times[times.size() / 2];
}
}
