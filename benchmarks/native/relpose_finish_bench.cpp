// Micro-benchmark of the relative-pose finish (relpose_finish.h degeneracy tests and the
// whole finish) and of the homography minimal solve / scoring, in C++ without the binding
// (not a test; compare two builds in one run, e.g. the headers of two commits; each command
// below is one line, wrapped here):
//
//   PYTHONPATH=$PWD python -c "import sys; sys.path.insert(0, 'tests'); import numpy as np;
//     from gavision import two_view as tvm; from test_two_view import K, make_pair;
//     u1, u2, *_ = make_pair(3, 1000, 7, noise=0.5, outliers=0.5); c = tvm._camera(K, 'K');
//     [np.ascontiguousarray(tvm._normalised(u, c, 'p')[0]).tofile(f) for u, f in ((u1, '/tmp/x1.bin'), (u2, '/tmp/x2.bin'))]"
//   g++ -O3 -march=x86-64-v3 -fno-math-errno -fno-trapping-math -std=c++17 -I[OLD_HEADERS] -Icpp/include
//     benchmarks/native/relpose_finish_bench.cpp -o /tmp/finish_bench && /tmp/finish_bench
//
// Prints the best of 15 rounds per problem (N = 1000 normalised points, 50 % outliers,
// 1 px at f = 510) and a checksum that two builds with the same results share.
#include <chrono>
#include <cstdio>
#include <vector>
#include "gavision/relpose_finish.h"
using namespace gv;
static double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }
void finish_main() {
  const int P = 3, N = 1000;
  std::vector<double> X1(P * N * 3), X2(P * N * 3);
  FILE* f = fopen("/tmp/x1.bin", "rb"); fread(X1.data(), 8, X1.size(), f); fclose(f);
  f = fopen("/tmp/x2.bin", "rb"); fread(X2.data(), 8, X2.size(), f); fclose(f);
  const double focal = 510.0;
  ransac::Options o = ransac::make_options(1.0, 0.9999, 100, 10000, 0, 0, true, true, 10, -1, 0.01, 100, 4194304);
  relpose::FinishOptions fo;
  fo.homography = ransac::make_options(1.0, 0.9999, 50, 100, 0, 0, true, true, 10, 4, 0.0, 100, 4194304);
  fo.rotation.mode = rigid::ROTATION; fo.rotation.confidence = 0.9999; fo.rotation.min_iterations = 20;
  fo.rotation.max_iterations = 50; fo.rotation.msac = true; fo.rotation.local_optimization = true;
  fo.rotation.lo_iterations = 10; fo.rotation.min_inliers = 3; fo.rotation.significance = 0.0;
  std::vector<double> pts(3 * N), dep(2 * N);
  double best = 1e9, bestd = 1e9; double chk = 0;
  std::vector<two_view::RelPoseOut> S; std::vector<std::vector<std::uint8_t>> IM;
  for (int b = 0; b < P; ++b) { IM.emplace_back(N); S.push_back(two_view::relpose_ransac(X1.data() + 3*N*b, X2.data() + 3*N*b, nullptr, N, focal, o, b, true, 2.0, 4, IM[b].data())); }
  for (int r = 0; r < 15; ++r) {
    double t0 = now(), dd = 0;
    for (int b = 0; b < P; ++b) {
      relpose::Data d{X1.data() + 3*N*b, X2.data() + 3*N*b, nullptr, N};
      double a0 = now();
      auto g = relpose::degeneracy(d, IM[b].data(), S[b].model.R, S[b].model.t, 1.0 / focal, fo, b);
      dd += now() - a0;
      auto res = relpose::finish(d, S[b].model.R, S[b].model.t, S[b].have, S[b].report.status, IM[b].data(), 1.0 / focal, focal, fo, b, pts.data(), dep.data());
      chk += res.rotor[1] + g.pure;
    }
    best = std::min(best, (now() - t0) / P); bestd = std::min(bestd, dd / P);
  }
  printf("degeneracy %.0f us, degeneracy+finish %.0f us per problem (chk %.12f)\n", bestd * 1e6, best * 1e6, chk);
}

void hyp_main() {
  const int N = 1000;
  std::vector<double> X1(3 * N * 3), X2(3 * N * 3);
  FILE* f = fopen("/tmp/x1.bin", "rb"); fread(X1.data(), 8, X1.size(), f); fclose(f);
  f = fopen("/tmp/x2.bin", "rb"); fread(X2.data(), 8, X2.size(), f); fclose(f);
  std::vector<double> h1(2 * N), h2(2 * N);
  for (int i = 0; i < N; ++i) h1[2*i] = X1[3*i], h1[2*i+1] = X1[3*i+1], h2[2*i] = X2[3*i], h2[2*i+1] = X2[3*i+1];
  two_view::HomographyEstimator est(h1.data(), h2.data(), N);
  const int T = 20000;
  std::vector<std::int64_t> idx(4 * T);
  for (int t = 0; t < 4 * T; ++t) idx[t] = (t * 7919 + (t / 4) * 104729) % N;
  la::Mat3 H[1]; double s = 0; int good = 0;
  double best_solve = 1e9, best_score = 1e9;
  for (int r = 0; r < 5; ++r) {
    double t0 = now();
    for (int t = 0; t < T; ++t) { good += est.minimal(&idx[4 * t], H); s += H[0].a[0]; }
    double t1 = now();
    std::int64_t cnt;
    for (int t = 0; t < 2000; ++t) { H[0].a[0] = 1 + 1e-6 * t; s += est.score(H[0], 1e-5, true, INFINITY, &cnt); }
    double t2 = now();
    best_solve = std::min(best_solve, (t1 - t0) / T); best_score = std::min(best_score, (t2 - t1) / 2000);
  }
  printf("minimal %.2f us, score (N=%d) %.2f us = %.2f ns/pt  (%d %.15g)\n", best_solve * 1e6, N, best_score * 1e6, best_score * 1e9 / N, good, s);
}
int main() { finish_main(); hyp_main(); }
