"""Every tuning threshold and tolerance of gavision, in one place.

These are performance cut-overs (block sizes, when a batched LAPACK call beats the
element-wise path) and numerical tolerances (convergence tests, small-angle switches).
None changes the mathematical result beyond rounding, except where a tolerance says so.
A module that needs one imports it from here; nothing else defines such a number.
Measured on the project's 2-core x86-64 machine (see benchmarks/).
"""

from __future__ import annotations

# ----------------------------------------------------------------- rotor kernels (kernels.rotor)
#: rows per cache-sized block of the numpy element-wise driver ``_ew``
ROTOR_CHUNK = 8192

# ------------------------------------------------- rigid moments / QCP (kernels.moments)
#: points per block when accumulating moments and residual sums (cache-sized temporaries)
RIGID_BLOCK = 1 << 14
#: Newton iterations cap for the QCP largest eigenvalue
QCP_MAX_NEWTON = 30
#: |centroid|^2 / spread above which moments are recomputed on shifted data (cancellation)
MOMENT_CANCEL = 64.0
#: points below which masked sums use a mask matrix product
MOMENT_MASK_BELOW = 64
#: points: one problem up to this size takes the single 7x7 moment product
MOMENT_ONE_GEMM_BELOW = 2048
#: batch sizes below which one batched LAPACK ``eigh`` of Horn's K beats QCP entries
EIGH_BELOW_NUMPY = 100
EIGH_BELOW_TORCH = 400

# ------------------------------------------------------------ LM pose (optim.lm_pose)
#: step tolerance (rad / relative translation), float64 and float32
LM_STEP_TOL_F64, LM_STEP_TOL_F32 = 1e-8, 1e-5
#: relative cost decrease below which an accepted step counts as converged
LM_DECREASE_TOL_F64, LM_DECREASE_TOL_F32 = 1e-10, 1e-6
#: initial Levenberg-Marquardt damping
LM_INITIAL_DAMPING = 1e-3

# ----------------------------------------------------------------- rotation vectors
#: |theta| below which rotation-vector maps use their Taylor series (branch-free where)
ROTVEC_SMALL_ANGLE = 1e-4

# ---------------------------------------------------------------------- RANSAC (robust)
#: COLMAP's dyn_num_trials_multiplier / PoseLib's dyn_num_trials_mult
DYN_TRIALS_MULTIPLIER = 3.0
# RANSAC's default min_inliers is sample_size + MIN_INLIERS_BEYOND_SAMPLE: one point beyond the
# minimal sample verifies it (P3P on 3 + 1, as OpenCV and pycolmap accept 4-point PnP); the
# significance test against chance guards the rest (C++: rigid_ransac.h, ransac_pnp binding)
MIN_INLIERS_BEYOND_SAMPLE = 1
#: residuals scored per block of a round (cache-sized temporaries)
SCORE_BLOCK = 2**17
#: LO iterates while a refit lowers the cost by more than this (relative)
LO_RTOL = 1e-9
#: re-pairings for the chance-rate test: about CHANCE_PAIRS pairs, within [MIN, MAX] shuffles
MIN_SHUFFLES, MAX_SHUFFLES, CHANCE_PAIRS = 2, 256, 5000
#: hypotheses per problem from which the GEMM residual forms pay off (float64 only)
GEMM_MIN_MODELS = 8
#: RANSAC thresholds tau allowed: tau^2 (the MSAC cap, compared with squared residuals)
#: must be a normal float64; outside, RansacOptions raises OptionError (rescale the data)
RANSAC_THRESHOLD_BOUNDS = (1e-150, 1e150)
#: PnP RANSAC: the default reprojection threshold (px, as COLMAP / PoseLib) and the final
#: Cauchy refinement's default scale as a fraction of the threshold (PoseLib's
#: estimate_absolute_pose sets its bundle's loss scale to half the threshold)
PNP_DEFAULT_THRESHOLD = 12.0
PNP_FINAL_SCALE_RATIO = 0.5

# ---------------------------------------------------------------------- scale normalisation
#: world-point magnitudes outside this range are rescaled (by a power of two, exactly)
#: before P3P / PnP: their depth and distance tolerances are absolute
POSE_SCALE_BOUNDS = (1e-6, 1e6)

# gavision.cv.solvePnP restarts LM from several hypotheses (P3P candidates, the planar mirror)
# for rational / thin-prism / tilted cameras or a radial / tangential coefficient above this
STRONG_DISTORTION_COEFFICIENT = 1.0
# ... from this many P3P candidates (the lowest reprojection RMSE of 8 triplets' candidates)
MULTI_START_KEEP = 4
# ... screened: LM runs this many iterations from every start, and only the unconverged
# starts whose rmse is within this factor of the best one go on to the full iteration cap
MULTI_START_SCREEN_ITERATIONS = 15
MULTI_START_SCREEN_MARGIN = 1.1
# ----------------------------------------------------------- motors (motor_estimation)
#: normalised Gauss-Newton information (Jacobi-scaled, smallest / largest eigenvalue)
#: below which a motor problem is DEGENERATE: some direction of motion is determined a
#: thousand times worse (in standard error) than the best one, e.g. a corridor's slide
#: fixed only by fitting noise (~1e-8); well-posed mixed problems measure 1e-3 .. 0.5
MOTOR_DEGENERATE_TOL = 1e-6
#: Gauss-Newton step (rad + relative translation) at which the motor refinement stops
MOTOR_STEP_TOL_F64, MOTOR_STEP_TOL_F32 = 1e-12, 1e-6
#: ridge (relative to the trace) keeping the closed form's dual block invertible
MOTOR_RIDGE = 1e-13
# ----------------------------------------------------------- relative pose (two_view)
#: condition number of the Sampson normal equations J^T J (5 x 5) above which the
#: relative-pose covariance is reported as undefined (zeros)
COVARIANCE_MAX_CONDITION = 1e14

# ----------------------------------------------------------- generalized relative pose
#: camera-centre spread (relative to the largest centre coordinate, at least 1, before
#: RANSAC; to |t| + spread after it) below which a rig counts as central (one centre per
#: position: the metric scale is unobservable)
GENREL_CENTRAL_TOL = 1e-9
#: condition number of the Sampson normal equations (translation columns scaled by the
#: rig's size + |t|) above which the scale is reported unobservable (DEGENERATE)
GENREL_MAX_CONDITION = 1e12
#: largest standard deviation of the translation, relative to |t| + the rig's size, that
#: still counts as a metric estimate (above it: DEGENERATE, the scale unobservable)
GENREL_MAX_SCALE_STD = 0.5
#: rounds of (LM on the inliers, re-select the inliers) after RANSAC
GENREL_FINAL_ROUNDS = 5
#: LO / refinement of the generalized relative pose fit the matches with r^2 <= this x tau^2
#: (PoseLib's relaxed inlier set) with the truncated loss at tau
GENREL_LO_WIDEN = 5.0
#: after RANSAC, LO from the GENREL_MULTISTART_TOP best raw hypotheses of its samples (at
#: most its first GENREL_MULTISTART_SAMPLES, which bounds the candidates the native kernel
#: records: about 100 bytes each, up to 10 a sample; kept when it lowers the MSAC cost)
GENREL_MULTISTART_SAMPLES = 20000
GENREL_MULTISTART_TOP = 8

# ----------------------------------------------------------- relative-pose search (native)
#: the native relative-pose LO (cpp/include/gavision/two_view_ransac.h RelPoseSearch, whose
#: defaults are these values): PoseLib's, the points with r^2 <= RELPOSE_LO_WIDEN x tau^2 of
#: the start, then RELPOSE_LO_STEPS Levenberg-Marquardt iterations on the truncated loss
#: sum min(r^2, tau^2) over them (<= 0: the least-squares LO of the reference path)
RELPOSE_LO_WIDEN = 5.0
RELPOSE_LO_STEPS = 25
#: after the search, LO from the RELPOSE_MULTISTART_TOP candidates of lowest raw MSAC cost
#: among every minimal sample's, the lowest refit kept when it lowers the search's cost
#: (0: none). The search LOs only raw-cost records; at 75 % outliers the candidates that
#: refit into the true basin are measured ranked 2nd-7th (benchmarks/relpose_diag.py)
RELPOSE_MULTISTART_TOP = 8
#: the final relative-pose refinement's second start (least squares on the support, then
#: the Cauchy LM; two_view._refine_on_inliers and two_view_ransac.h relpose_ransac) replaces
#: the first when its Cauchy cost is below (1 - RELPOSE_FINAL_RESTART_MARGIN) x the first's:
#: another basin of the final objective, never the same minimum reached twice
RELPOSE_FINAL_RESTART_MARGIN = 1e-06

# ----------------------------------------------------------- two-view degeneracy tests
#: the pure-rotation and planar tests of two_view._degeneracy measure the rotation-only and
#: the homography models at the data's own scale: a match counts for them when its
#: transfer error is within this many robust scales (1.4826 x the median |Sampson error|
#: of the full model on its inliers, rounded down to a power of two), capped at twice the
#: caller's threshold. For a genuine rotation / plane with image noise sigma the transfer
#: error is Rayleigh with scale sqrt(2) sigma and the Sampson error half-normal with scale
#: sigma: 8 scales rounded down (>= 4 sigma) hold 98 % of the matches, above
#: PURE_ROTATION_RATIO and PLANAR_RATIO (0.8)
DATA_SCALE_FACTOR = 8.0
#: smallest such threshold (normalised image units): exact data stays exact
DATA_SCALE_FLOOR = 1e-9

# ----------------------------------------------------------- fundamental-matrix plane check
#: the plane check after the seven-point search (two_view_ransac.h plane_check, DEGENSAC,
#: Chum, Werner & Matas 2005) runs when one homography holds at least this share of the F
#: inliers: then a seven-point sample holds 5 of 7 points on the plane with probability
#: >= 0.65, and its F is arbitrary off the plane
FUNDAMENTAL_PLANE_RATIO = 5.0 / 7.0
#: the homography's transfer threshold, in multiples of the F (Sampson) threshold
FUNDAMENTAL_PLANE_H_FACTOR = 2.0
#: two-point epipole hypotheses of the plane-and-parallax search (the exact stopping
#: rule on the off-plane support decides in between)
FUNDAMENTAL_PARALLAX_HYPOTHESES = (20, 500)
#: off-plane inliers (two sampled + six confirming) below which a dominant plane leaves F
#: undefined (DEGENERATE): six chance matches of random points to the epipolar lines of
#: one of 500 hypotheses are improbable (< 1e-4 at 1 px in a 640 px image with 50 outliers)
FUNDAMENTAL_PARALLAX_MIN_POINTS = 8
#: least-squares epipole refits (LO) of each new best plane-and-parallax hypothesis
FUNDAMENTAL_PARALLAX_LO_ITERATIONS = 10
#: smallest homography threshold of the plane check (pixels; its data-scale rule is that
#: of DATA_SCALE_FACTOR): exact data stays exact
FUNDAMENTAL_PLANE_SCALE_FLOOR = 1e-6
#: the plane check of the all-inlier fundamental matrix (estimate_fundamental(ransac=None)):
#: its Sampson threshold is max(the default 1 px, this many robust sigmas, 1.4826 x the
#: median Sampson error of the eight-point F over all points), rounded up to a power of two
FUNDAMENTAL_PLANE_ALL_INLIER_SIGMAS = 3.0

# estimate_homography(ransac=None): a point set whose centred 2x2 scatter has
# lambda_min <= HOMOGRAPHY_COLLINEAR_TOL * lambda_max is collinear (H undetermined: DEGENERATE);
# sqrt(1e-14) ~ 1e-7 relative spread off the line, the all-point analogue of the minimal
# sample's relative-area test (two_view._not_collinear, homography.h not_collinear)
HOMOGRAPHY_COLLINEAR_TOL = 1e-14
#: the noise-aware plane decision of the all-inlier fundamental matrix: a DEGENERATE of its
#: plane check stands only when a homography explains the points as well as F at the data's
#: noise sigma (1.4826 x the median Sampson error of F), by Torr's GRIC (Torr 1998, "Geometric
#: motion segmentation and model selection"): GRIC = sum min(e^2 / sigma^2, lambda3 (r - d))
#: + ln(r) d n + ln(r n) k, r = 4, (d, k) = (3, 7) for F and (2, 8) for H, lambda3 = 2.
#: The homography is fitted robustly (four-point RANSAC, then the symmetric-transfer LM) at
#: this many sigmas of transfer error: a true plane's transfer error is Rayleigh with scale
#: sqrt(2) sigma, 4 sqrt(2) sigma holds all but exp(-8) = 3e-4 of its points
FUNDAMENTAL_PLANE_GRIC_H_SIGMAS = 4.0 * 2.0 ** 0.5
FUNDAMENTAL_PLANE_GRIC_LAMBDA3 = 2.0
#: ... by a margin of this many sqrt(n): on a plane GRIC(F) - GRIC(H) has mean
#: (ln 4 - 0.93) n - ln(4 n) and standard deviation ~1.45 sqrt(n) (two_view._gric_prefers_f)
FUNDAMENTAL_PLANE_GRIC_MARGIN = 4.0
