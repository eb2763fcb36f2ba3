// One numpy problem of estimate_rotation / estimate_rigid, result object included: the
// binding checks the structure, runs rigid::estimate (rigid.h) and builds the finished
// RotationEstimate / RigidEstimate, so the public call is O(1) Python around this one call.
//
// The result is what registration's reference layout asks for, built from Python objects
// registration hands over once (rigid_single_setup): the result classes, the index keys
// that cut the one float64 output array into the rotor components, translation and
// scalars, the shared int scalars (status, success, small counts), the read-only constant
// weight / inlier views of unweighted problems, and the function that raises the typed
// errors for NaN / inf data. Instances are made as object.__new__(cls) and their fields set
// by object.__setattr__, as a frozen dataclass's generated __init__ stores them (without that
// __init__'s Python frames and without validating kernel output).
//
// Two layouts: a (N, 3) problem gives numpy scalars and (4,) / (3,) views; a (1, N, 3)
// batch of one gives the batched call's (1,)-shaped fields. Structure either does not take
// (dtype, shape, N too small, non-contiguous) gives None: the caller's general path then
// converts or raises. No pass over the points happens outside rigid::estimate.
#include <Python.h>

#include <cfloat>
#include <cmath>
#include <cstdint>

#include "gavision/bind.h"
#include "gavision/rigid.h"
#include "gavision/rigid_arrays.h"

namespace {
namespace rg = gv::rigid;

constexpr std::int64_t kReleaseGil = 1 << 14;  // points: below, the GIL round trip costs more
constexpr int kFields = 14;
// in the order of the result dataclasses' fields
const char* const kFieldNames[kFields] = {"rotor",       "rmse",          "success",       "status",
                                          "conditioning", "weights",      "inliers",       "num_inliers",
                                          "num_iterations", "ransac_report", "noise_ratio", "covariance",
                                          "translation", "scale"};
enum Field { ROTOR, RMSE, SUCCESS, STATUS, COND, WEIGHTS, INLIERS, NUM_INLIERS, NUM_ITER, REPORT, NOISE, COV,
             TRANSLATION, SCALE };

// One layout's constants (new references, kept for the process's lifetime: the module and
// registration outlive every call, so they are never released).
struct Layout {
  PyObject* out_shape[4];  // np.empty argument: without covariance, then with it per mode
  PyObject* index[6];      // keys into out: rotor, translation, scale, rmse, conditioning, covariance
  PyObject* cov_shape[3];  // reshape argument of the covariance view per mode
  PyObject* status;        // tuple: status code -> its shared value
  PyObject* success;       // tuple: status code -> success value
  PyObject* counts;        // tuple: count -> its shared value
  PyObject* count_fn;      // count -> value, beyond the tuple
  PyObject* zero_i;        // num_iterations
  PyObject* zero_f;        // noise_ratio
  PyObject* unweighted;    // dict: N -> (weights, inliers) constant views
  PyObject* unweighted_fn; // N -> (weights, inliers), filling the dict
};

struct Context {
  bool ready = false;
  PyObject* rotor_type = nullptr;
  PyObject* result_type[2] = {nullptr, nullptr};  // RotationEstimate, RigidEstimate
  PyObject* raise_fn = nullptr;                   // (src, dst, weights, bad_weights) -> raises
  PyObject* empty = nullptr;                      // numpy.empty
  PyObject* empty_args = nullptr;                 // ()
  PyObject* key[kFields] = {};
  PyObject* components = nullptr;
  PyObject* reshape = nullptr;
  Layout layout[2];
};
Context ctx;

nb::object owned(PyObject* p) {  // a new reference, or the pending Python error
  if (!p) throw nb::python_error();
  return nb::steal(p);
}

PyObject* keep(nb::handle h) {
  Py_INCREF(h.ptr());
  return h.ptr();
}

void take_layout(Layout& L, const nb::tuple& t) {
  if (t.size() != 11) throw nb::value_error("rigid_single_setup: a layout is an 11-tuple");
  const nb::tuple shapes = nb::borrow<nb::tuple>(t[0]), index = nb::borrow<nb::tuple>(t[1]),
                  cov = nb::borrow<nb::tuple>(t[2]);
  if (shapes.size() != 4 || index.size() != 6 || cov.size() != 3)
    throw nb::value_error("rigid_single_setup: expected 4 out shapes, 6 index keys, 3 covariance shapes");
  for (int k = 0; k < 4; ++k) L.out_shape[k] = keep(shapes[k]);
  for (int k = 0; k < 6; ++k) L.index[k] = keep(index[k]);
  for (int k = 0; k < 3; ++k) L.cov_shape[k] = keep(cov[k]);
  L.status = keep(t[3]), L.success = keep(t[4]), L.counts = keep(t[5]), L.count_fn = keep(t[6]);
  L.zero_i = keep(t[7]), L.zero_f = keep(t[8]), L.unweighted = keep(t[9]), L.unweighted_fn = keep(t[10]);
  if (!PyTuple_Check(L.status) || PyTuple_GET_SIZE(L.status) < 64 || !PyTuple_Check(L.success) ||
      PyTuple_GET_SIZE(L.success) < 64 || !PyTuple_Check(L.counts) || !PyDict_Check(L.unweighted))
    throw nb::value_error("rigid_single_setup: status / success tuples of 64, a counts tuple, a dict");
}

// object.__new__(cls)
nb::object instance(PyObject* cls) {
  return owned(PyBaseObject_Type.tp_new(reinterpret_cast<PyTypeObject*>(cls), ctx.empty_args, nullptr));
}

// object.__setattr__(obj, name, value), as a frozen dataclass's __init__ stores its fields
void set_attr(const nb::object& obj, PyObject* name, PyObject* value) {
  if (PyObject_GenericSetAttr(obj.ptr(), name, value) != 0) throw nb::python_error();
}
void set(const nb::object& obj, int field, PyObject* value) { set_attr(obj, ctx.key[field], value); }

template <class T>
nb::object solve(nb::handle src, nb::handle dst, nb::handle weights, const T* pa, const T* pb, const T* pw,
                 std::int64_t n, int mode, bool cov, int lay) {
  Layout& L = ctx.layout[lay];
  nb::object out = owned(PyObject_Vectorcall(ctx.empty, &L.out_shape[cov ? 1 + mode : 0], 1, nullptr));
  double* po;
  {
    Py_buffer buf;
    if (PyObject_GetBuffer(out.ptr(), &buf, PyBUF_WRITABLE) != 0) throw nb::python_error();
    po = static_cast<double*>(buf.buf);
    PyBuffer_Release(&buf);  // numpy keeps the data while `out` lives
  }
  const std::size_t un = std::size_t(n);
  nb::object inl;
  bool* pin = nullptr;
  if (pw) {  // w > 0, allocated here (Python allocates nothing of size N)
    auto x = lay == 0 ? gv::arr::alloc<bool>({un}) : gv::arr::alloc<bool>({1, un});
    pin = x.data();
    inl = nb::cast(x);
  }
  rg::Estimate e;
  double* pc = cov ? po + 10 : nullptr;
  if (n >= kReleaseGil) {
    nb::gil_scoped_release release;
    e = rg::estimate(pa, pb, pw, n, mode, false, pin, pc);
  } else {
    e = rg::estimate(pa, pb, pw, n, mode, false, pin, pc);
  }
  const rg::Fit& f = e.fit;
  for (int k = 0; k < 4; ++k) po[k] = f.q[k];
  for (int k = 0; k < 3; ++k) po[4 + k] = f.t[k];
  po[7] = f.s, po[8] = f.rmse, po[9] = f.cond;
  const int st = int(f.status);
  if (e.bad_weights || st == gv::NON_FINITE) {
    // raises the reference path's typed error for NaN / inf / negative input; finite data
    // whose result overflowed keeps NON_FINITE with finite numbers
    owned(PyObject_CallFunctionObjArgs(ctx.raise_fn, src.ptr(), dst.ptr(), weights.ptr(),
                                       e.bad_weights ? Py_True : Py_False, nullptr));
    const std::size_t d = mode == 0 ? 3 : (mode == 1 ? 6 : 7), len = 10 + (cov ? d * d : 0);
    for (std::size_t k = 7; k < len; ++k)
      if (!std::isfinite(po[k])) po[k] = DBL_MAX;
  }
  nb::object wout;
  if (!pw) {
    nb::object key = owned(PyLong_FromLongLong(n));
    PyObject* views = PyDict_GetItemWithError(L.unweighted, key.ptr());  // borrowed
    nb::object made;
    if (!views) {
      if (PyErr_Occurred()) throw nb::python_error();
      made = owned(PyObject_CallOneArg(L.unweighted_fn, key.ptr()));
      views = made.ptr();
    }
    if (!PyTuple_Check(views) || PyTuple_GET_SIZE(views) != 2) throw nb::type_error("unweighted views: a pair");
    wout = nb::borrow(PyTuple_GET_ITEM(views, 0));
    inl = nb::borrow(PyTuple_GET_ITEM(views, 1));
  } else if (e.kw == 1.0) {
    wout = nb::borrow(weights);
  } else {  // the weights were rescaled by a power of two: report those used (exact)
    auto x = lay == 0 ? gv::arr::alloc<T>({un}) : gv::arr::alloc<T>({1, un});
    const T kw = T(e.kw);
    for (std::int64_t i = 0; i < n; ++i) x.data()[i] = pw[i] / kw;
    wout = nb::cast(x);
  }
  nb::object rot = instance(ctx.rotor_type);
  set_attr(rot, ctx.components, owned(PyObject_GetItem(out.ptr(), L.index[0])).ptr());
  nb::object obj = instance(ctx.result_type[mode == 0 ? 0 : 1]);
  set(obj, ROTOR, rot.ptr());
  set(obj, RMSE, owned(PyObject_GetItem(out.ptr(), L.index[3])).ptr());
  set(obj, SUCCESS, PyTuple_GET_ITEM(L.success, st & 63));
  set(obj, STATUS, PyTuple_GET_ITEM(L.status, st & 63));
  set(obj, COND, owned(PyObject_GetItem(out.ptr(), L.index[4])).ptr());
  set(obj, WEIGHTS, wout.ptr());
  set(obj, INLIERS, inl.ptr());
  const std::int64_t nnz = f.nnz;
  if (nnz >= 0 && nnz < PyTuple_GET_SIZE(L.counts)) {
    set(obj, NUM_INLIERS, PyTuple_GET_ITEM(L.counts, nnz));
  } else {
    nb::object k = owned(PyLong_FromLongLong(nnz));
    set(obj, NUM_INLIERS, owned(PyObject_CallOneArg(L.count_fn, k.ptr())).ptr());
  }
  set(obj, NUM_ITER, L.zero_i);
  set(obj, REPORT, Py_None);
  set(obj, NOISE, L.zero_f);
  if (cov) {
    nb::object v = owned(PyObject_GetItem(out.ptr(), L.index[5]));
    set(obj, COV, owned(PyObject_CallMethodOneArg(v.ptr(), ctx.reshape, L.cov_shape[mode])).ptr());
  } else {
    set(obj, COV, Py_None);
  }
  if (mode != 0) {
    set(obj, TRANSLATION, owned(PyObject_GetItem(out.ptr(), L.index[1])).ptr());
    set(obj, SCALE, owned(PyObject_GetItem(out.ptr(), L.index[2])).ptr());
  }
  return obj;
}

using F = nb::ndarray<nb::ro, nb::c_contig, nb::device::cpu>;

}  // namespace

GV_BIND(rigid_single) {
  m.def(
      "rigid_single_setup",
      [](nb::handle rotor, nb::handle rotation_estimate, nb::handle rigid_estimate, nb::handle raise_fn,
         nb::handle empty, nb::tuple scalar_layout, nb::tuple batch_layout) {
        for (nb::handle t : {rotor, rotation_estimate, rigid_estimate})
          if (!PyType_Check(t.ptr())) throw nb::type_error("rigid_single_setup: expected classes");
        if (ctx.ready) return;  // once per process (registration calls it on first use)
        take_layout(ctx.layout[0], scalar_layout);
        take_layout(ctx.layout[1], batch_layout);
        ctx.rotor_type = keep(rotor);
        ctx.result_type[0] = keep(rotation_estimate), ctx.result_type[1] = keep(rigid_estimate);
        ctx.raise_fn = keep(raise_fn), ctx.empty = keep(empty);
        ctx.empty_args = owned(PyTuple_New(0)).release().ptr();
        for (int k = 0; k < kFields; ++k) ctx.key[k] = PyUnicode_InternFromString(kFieldNames[k]);
        ctx.components = PyUnicode_InternFromString("components");
        ctx.reshape = PyUnicode_InternFromString("reshape");
        ctx.ready = true;
      },
      "Hand over, once, the Python objects rigid_single builds results from (registration does).");
  m.def(
      "rigid_single",
      [](nb::handle src, nb::handle dst, nb::handle weights, int mode, bool cov) -> nb::object {
        if (!ctx.ready) throw nb::type_error("rigid_single: call rigid_single_setup first");
        if (mode < 0 || mode > 2) throw nb::value_error("mode: expected 0 (rotation), 1 (rigid) or 2 (similarity)");
        F a, b, w;
        if (!nb::try_cast(src, a, false) || !nb::try_cast(dst, b, false)) return nb::none();
        const int lay = a.ndim() == 2 ? 0 : 1;
        if (lay == 1 && (a.ndim() != 3 || a.shape(0) != 1)) return nb::none();
        const std::int64_t n = std::int64_t(a.shape(lay));
        if (lay == 0 ? !(gv::has_shape(a, {n, 3}) && gv::has_shape(b, {n, 3}))
                     : !(gv::has_shape(a, {1, n, 3}) && gv::has_shape(b, {1, n, 3})))
          return nb::none();
        if (n < (mode == 0 ? 2 : 3)) return nb::none();
        const bool f64 = a.dtype() == nb::dtype<double>();
        if (!(f64 || a.dtype() == nb::dtype<float>()) || b.dtype() != a.dtype()) return nb::none();
        const bool has_w = !weights.is_none();
        if (has_w && (!nb::try_cast(weights, w, false) || w.dtype() != a.dtype() ||
                      !(lay == 0 ? gv::has_shape(w, {n}) : gv::has_shape(w, {1, n}))))
          return nb::none();
        if (f64)
          return solve<double>(src, dst, weights, static_cast<const double*>(a.data()),
                               static_cast<const double*>(b.data()),
                               has_w ? static_cast<const double*>(w.data()) : nullptr, n, mode, cov, lay);
        return solve<float>(src, dst, weights, static_cast<const float*>(a.data()),
                            static_cast<const float*>(b.data()), has_w ? static_cast<const float*>(w.data()) : nullptr,
                            n, mode, cov, lay);
      },
      nb::arg("src"), nb::arg("dst"), nb::arg("weights").none(), nb::arg("mode"), nb::arg("cov"),
      "One C-contiguous numpy problem, (N, 3) (scalar fields) or (1, N, 3) (a batch of one), of "
      "estimate_rotation (mode 0) / estimate_rigid (1, 2 with scale): the finished result object, "
      "or None when the arguments do not have that structure (nothing is converted). NaN / inf "
      "data raise the reference path's typed error.");
}
