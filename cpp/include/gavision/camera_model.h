// Pinhole camera with OpenCV's full lens distortion (radial-tangential, rational, thin
// prism, tilted sensor): the model of gavision/camera.py, evaluated per point in double.
//
//   xn, yn = x / z, y / z,   r2 = xn^2 + yn^2
//   radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
//   xd = xn radial + 2 p1 xn yn + p2 (r2 + 2 xn^2) + s1 r2 + s2 r2^2
//   yd = yn radial + p1 (r2 + 2 yn^2) + 2 p2 xn yn + s3 r2 + s4 r2^2
//   (xt, yt, wt) = T (xd, yd, 1)     (tilt homography T = Camera.tilt_matrix; 1 / wt := 1 at wt = 0)
//   u, v = fx xt / wt + cx, fy yt / wt + cy
//
// Brown, "Decentering distortion of lenses", 1966; OpenCV calib3d (CALIB_RATIONAL_MODEL,
// CALIB_THIN_PRISM_MODEL, CALIB_TILTED_MODEL). The 14-coefficient model of
// cv2.projectPoints. As in camera.py: |z| <= tiny counts as z = 0 (1/z := 1), normalised
// coordinates are clamped to +-bound (1e12; float32 inputs 1e3) and the Jacobian is that of
// the clamped map; `f32` selects the float32 constants so both backends decide alike.
#pragma once
#include <algorithm>
#include <cmath>

namespace gv {
namespace pnp {

struct CameraModel {
  double fx = 1, fy = 1, cx = 0, cy = 0;
  double k1 = 0, k2 = 0, p1 = 0, p2 = 0, k3 = 0, k4 = 0, k5 = 0, k6 = 0;
  double max_radius = INFINITY;  // Camera.max_radius (computed in Python)
  double s1 = 0, s2 = 0, s3 = 0, s4 = 0;               // thin prism
  double T[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};           // tilt homography (row-major)
  bool distorted = false, rational = false, prism = false, tilted = false, f32 = false;

  // Sizes of the parameter block (camera.py Camera._param_block).
  static constexpr int kBasic = 13, kFull = 26;

  // params (size kBasic or kFull): fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6,
  // max_radius[, s1, s2, s3, s4, T00, T01, T02, T10, T11, T12, T20, T21, T22]
  static CameraModel from_params(const double* p, bool f32, int size = kBasic) {
    CameraModel c;
    c.fx = p[0]; c.fy = p[1]; c.cx = p[2]; c.cy = p[3];
    c.k1 = p[4]; c.k2 = p[5]; c.p1 = p[6]; c.p2 = p[7];
    c.k3 = p[8]; c.k4 = p[9]; c.k5 = p[10]; c.k6 = p[11];
    c.max_radius = p[12];
    if (size >= kFull) {
      c.s1 = p[13]; c.s2 = p[14]; c.s3 = p[15]; c.s4 = p[16];
      for (int k = 0; k < 9; ++k) c.T[k] = p[17 + k];
    }
    c.rational = c.k4 != 0.0 || c.k5 != 0.0 || c.k6 != 0.0;
    c.prism = c.s1 != 0.0 || c.s2 != 0.0 || c.s3 != 0.0 || c.s4 != 0.0;
    const double I[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    for (int k = 0; k < 9; ++k) c.tilted = c.tilted || c.T[k] != I[k];
    c.distorted = c.rational || c.prism || c.tilted || c.k1 != 0.0 || c.k2 != 0.0 || c.p1 != 0.0 ||
                  c.p2 != 0.0 || c.k3 != 0.0;
    c.f32 = f32;
    return c;
  }
  double bound() const { return f32 ? 1e3 : 1e12; }
  double tiny_depth() const { return f32 ? 1e-10 : 1e-150; }

  // distortion (then the tilt) of normalised coordinates; with d != nullptr also its
  // Jacobian (dxx, dxy, dyx, dyy)
  void distort(double xn, double yn, double& xd, double& yd, double* d) const {
    const double r2 = xn * xn + yn * yn;
    const double xy = xn * yn;
    if (!distorted) {
      xd = xn; yd = yn;
      if (d) { d[0] = 1; d[1] = 0; d[2] = 0; d[3] = 1; }
      return;
    }
    const double a = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    double b = 1.0, radial;
    if (rational) {
      b = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
      if (b == 0) b = tiny_depth();
      radial = a / b;
    } else {
      radial = a;
    }
    xd = xn * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xn * xn);
    yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xy;
    if (prism) {
      xd += r2 * (s1 + s2 * r2);
      yd += r2 * (s3 + s4 * r2);
    }
    double xt = xd, yt = yd, inv_w = 1.0;
    if (tilted) {
      const double wt = T[6] * xd + T[7] * yd + T[8];
      inv_w = 1.0 / (wt == 0 ? 1.0 : wt);
      xt = (T[0] * xd + T[1] * yd + T[2]) * inv_w;
      yt = (T[3] * xd + T[4] * yd + T[5]) * inv_w;
    }
    if (!d) {
      xd = xt; yd = yt;
      return;
    }
    const double da = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
    double dradial;
    if (rational) {
      const double db = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2);
      dradial = (da * b - a * db) / (b * b);
    } else {
      dradial = da;
    }
    d[0] = radial + 2.0 * xn * xn * dradial + 2.0 * p1 * yn + 6.0 * p2 * xn;
    d[1] = 2.0 * xy * dradial + 2.0 * p1 * xn + 2.0 * p2 * yn;
    d[2] = 2.0 * xy * dradial + 2.0 * p1 * xn + 2.0 * p2 * yn;
    d[3] = radial + 2.0 * yn * yn * dradial + 6.0 * p1 * yn + 2.0 * p2 * xn;
    if (prism) {  // d(s1 r2 + s2 r2^2) / d xn = 2 xn (s1 + 2 s2 r2), ...
      const double gx = 2.0 * (s1 + 2.0 * s2 * r2), gy = 2.0 * (s3 + 2.0 * s4 * r2);
      d[0] += gx * xn; d[1] += gx * yn;
      d[2] += gy * xn; d[3] += gy * yn;
    }
    if (tilted) {  // chain rule through the homography: d(xt/wt)/d xd = (T00 - xt T20) / wt, ...
      const double t00 = (T[0] - xt * T[6]) * inv_w, t01 = (T[1] - xt * T[7]) * inv_w;
      const double t10 = (T[3] - yt * T[6]) * inv_w, t11 = (T[4] - yt * T[7]) * inv_w;
      const double a = d[0], b = d[1], c = d[2], e = d[3];
      d[0] = t00 * a + t01 * c; d[1] = t00 * b + t01 * e;
      d[2] = t10 * a + t11 * c; d[3] = t10 * b + t11 * e;
    }
    xd = xt; yd = yt;
  }

  // Camera._project of one camera-frame point: pixel (pu, pv) and, with J != nullptr,
  // d pixel / d point as rows (J[0..2] for u, J[3..5] for v).
  void project(double x, double y, double z, double& pu, double& pv, double* J) const {
    const bool nz = std::fabs(z) > tiny_depth();
    const double zs = nz ? z : 1.0;
    const double inv_z = 1.0 / zs;
    const double bd = bound();
    const double xr = x / zs, yr = y / zs;
    const double xn = std::min(std::max(xr, -bd), bd);
    const double yn = std::min(std::max(yr, -bd), bd);
    double xd, yd, d[4];
    distort(xn, yn, xd, yd, J ? d : nullptr);
    pu = fx * xd + cx;
    pv = fy * yd + cy;
    if (!J) return;
    const double gx = std::fabs(xr) <= bd ? inv_z : 0.0;
    const double gy = std::fabs(yr) <= bd ? inv_z : 0.0;
    const double a = (fx * d[0]) * gx, b = (fx * d[1]) * gy;
    const double c = (fy * d[2]) * gx, e = (fy * d[3]) * gy;
    J[0] = a; J[1] = b; J[2] = nz ? -(a * xn + b * yn) : 0.0;
    J[3] = c; J[4] = e; J[5] = nz ? -(c * xn + e * yn) : 0.0;
  }

  // Camera.unproject of one pixel (undistort by safeguarded Newton, then normalise).
  void unproject(double u, double v, double* bearing) const {
    double xd = (u - cx) / fx, yd = (v - cy) / fy;
    double x = xd, y = yd;
    if (distorted) undistort(xd, yd, x, y);
    const double n = std::sqrt(x * x + y * y + 1.0);
    bearing[0] = x / n; bearing[1] = y / n; bearing[2] = 1.0 / n;
  }

  void undistort(double xd, double yd, double& x, double& y, int max_iterations = 20) const {
    undistort_checked(xd, yd, x, y, max_iterations, -1.0);
  }

  // Camera.undistort of one point with its arguments: tol_px < 0 selects the default
  // tolerance (1e-9 px; float32 1e-3 px). Returns Camera.undistort's `converged`: the
  // final residual finite and within the tolerance (plus 16 ulps of the pixel offset) and,
  // where the radial distortion folds, |(x, y)| below max_radius.
  bool undistort_checked(double xd, double yd, double& x, double& y, int max_iterations,
                         double tol_px) const {
    if (!distorted) {
      x = xd; y = yd;
      return true;
    }
    const double bd = bound();
    const double sx = std::fabs(fx), sy = std::fabs(fy);
    auto residual = [&](double a, double b, double& ex, double& ey) {
      double fa, fb;
      distort(a, b, fa, fb, nullptr);
      ex = fa - xd; ey = fb - yd;
      return (sx * ex) * (sx * ex) + (sy * ey) * (sy * ey);
    };
    auto clip = [bd](double a) { return std::min(std::max(a, -bd), bd); };
    x = clip(xd); y = clip(yd);
    double ex, ey;
    double err = residual(x, y, ex, ey);
    if (tol_px < 0) tol_px = f32 ? 1e-3 : 1e-9;
    const double ulp = 16.0 * (f32 ? 1.2e-7 : 2.3e-16);
    const double t = tol_px + ulp * (sx * std::fabs(xd) + sy * std::fabs(yd));
    const double tol2 = t * t;
    const double tiny = f32 ? 1e-20 : 1e-30;
    for (int it = 0; it < max_iterations; ++it) {
      if (!(err > tol2)) break;
      double d[4], fa, fb;
      distort(x, y, fa, fb, d);
      double det = d[0] * d[3] - d[1] * d[2];
      if (std::fabs(det) < tiny) det = det < 0 ? -tiny : tiny;
      const double dx = (d[3] * ex - d[1] * ey) / det;
      const double dy = (d[0] * ey - d[2] * ex) / det;
      double nx = clip(x - dx), ny = clip(y - dy), nex, ney;
      double nerr = residual(nx, ny, nex, ney);
      bool better = std::isfinite(nerr) && nerr < err;
      if (!better) {
        double bx = nx, by = ny, bex = nex, bey = ney, berr = err;
        for (double alpha : {0.5, 0.25}) {
          double hx = clip(x - alpha * dx), hy = clip(y - alpha * dy), hex, hey;
          double herr = residual(hx, hy, hex, hey);
          if (std::isfinite(herr) && herr < berr) {
            bx = hx; by = hy; bex = hex; bey = hey; berr = herr; better = true;
          }
        }
        nx = bx; ny = by; nex = bex; ney = bey; nerr = berr;
      }
      if (better) { x = nx; y = ny; ex = nex; ey = ney; err = nerr; }
    }
    bool conv = std::isfinite(err) && err <= tol2;
    if (std::isfinite(max_radius)) conv = conv && x * x + y * y < max_radius * max_radius;
    return conv;
  }

  // Camera.unproject of one pixel with its arguments (see undistort_checked): the unit
  // bearing normalise((x, y, 1)), scaled by max(|x|, |y|, 1) first so that huge
  // coordinates do not overflow |v|^2. Returns `converged`.
  bool unproject_checked(double u, double v, double* bearing, int max_iterations, double tol_px) const {
    double x, y;
    const bool conv = undistort_checked((u - cx) / fx, (v - cy) / fy, x, y, max_iterations, tol_px);
    const double m = std::max(std::max(std::fabs(x), std::fabs(y)), 1.0);
    const double a = x / m, b = y / m, c = 1.0 / m;
    const double n = std::sqrt(a * a + b * b + c * c);
    bearing[0] = a / n; bearing[1] = b / n; bearing[2] = c / n;
    return conv;
  }

  // Camera.project's `valid` of one camera-frame point: z > tiny, neither normalised
  // coordinate clamped, and inside max_radius where the radial distortion folds.
  bool project_valid(double x, double y, double z) const {
    const bool nz = std::fabs(z) > tiny_depth();
    const double zs = nz ? z : 1.0;
    const double xr = x / zs, yr = y / zs, bd = bound();
    bool ok = z > tiny_depth() && std::fabs(xr) < bd && std::fabs(yr) < bd;
    if (ok && std::isfinite(max_radius)) ok = xr * xr + yr * yr < max_radius * max_radius;
    return ok;
  }
};

}  // namespace pnp
}  // namespace gv
