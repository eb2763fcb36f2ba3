"""
Many problems on a Dask cluster: ``gavision.dask`` on a local cluster
=====================================================================

:mod:`gavision.dask` takes dask arrays chunked along the batch axis and returns the same
result types as the in-process call, with lazy fields: one task per chunk, no scheduler
of its own. Here a local cluster of two worker processes
(:func:`gavision.dask.local_client`; on a real cluster pass the scheduler's address to
``distributed.Client`` instead) solves 1,600 seeded rigid registration problems of 100
points with 30 % outliers by RANSAC, in 8 chunks, and the result is compared with the
in-process call on the same numpy arrays: RANSAC's counter-based sampler draws the
same samples for problem b whichever chunk it lands in, so the answers agree.
"""

# %%
import time

import dask
import dask.array as da
import matplotlib.pyplot as plt
import numpy as np

import gavision as gv
import gavision.dask as gd
from data_synth import make_3d3d

p = make_3d3d(1600, 100, noise=0.005, outlier_ratio=0.3, seed=0)
src = da.from_array(p.src, chunks=(200, 100, 3))
dst = da.from_array(p.dst, chunks=(200, 100, 3))
opts = gv.RansacOptions(threshold=0.02, seed=0)

# Worker processes are forked: a script run top to bottom (as this page is) has no
# ``if __name__ == "__main__":`` guard for the default "spawn" start method to re-import.
dask.config.set({"distributed.worker.multiprocessing-method": "fork"})
client = gd.local_client(n_workers=2, threads_per_worker=1)
lazy = gd.estimate_rigid(src, dst, ransac=opts)       # builds the graph, computes nothing
print(type(lazy).__name__, "with lazy fields, e.g. success:", type(lazy.success).__name__)
t0 = time.perf_counter()
res = gd.compute(lazy)                                # every field, one pass over the graph
t_dask = time.perf_counter() - t0
t0 = time.perf_counter()
ref = gv.estimate_rigid(p.src, p.dst, ransac=opts)    # the in-process call
t_local = time.perf_counter() - t0
client.close()
client.cluster.close()

same = np.array_equal(res.inliers, ref.inliers) and np.array_equal(res.success, ref.success)
dev = float(np.abs(np.asarray(res.rotor.components) - np.asarray(ref.rotor.components)).max())
print(f"{int(res.success.sum())}/1600 succeeded; inliers identical to the in-process call: "
      f"{same}; max rotor difference {dev:.1e}")
print(f"dask, 2 workers: {t_dask:.2f} s (start-up of the cluster not included); "
      f"in process: {t_local:.2f} s")

# %%
# On one 2-core machine the cluster only adds scheduling and transfer to the same work;
# it pays where the problems outgrow one machine (see :doc:`/dask` for real clusters).
#
# Per-problem results straight from the lazy object: the inlier count against the true
# number of inliers, and the rotation error against the ground truth.
true_rotor = gv.Rotor(np.asarray(p.rotor))
rot_err = np.degrees(np.asarray((true_rotor.inv() * res.rotor).magnitude()))
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
n_inl = np.asarray(res.num_inliers)
axes[0].hist(n_inl, bins=np.arange(n_inl.min() - 0.5, n_inl.max() + 1.5))
axes[0].axvline(0.7 * 100, color="k", ls="--", label="true inliers (70)")
axes[0].set_xlabel("num_inliers per problem")
axes[0].legend()
axes[1].hist(rot_err, bins=40)
axes[1].set_xlabel("rotation error (deg)")
axes[1].set_title("1,600 problems solved on the cluster")
fig.tight_layout()
plt.show()
