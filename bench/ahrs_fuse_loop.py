"""The reference for ``palpate fuse`` end to end (bench_fusion): what a user writes with ahrs.

Usage: ``python bench/ahrs_fuse_loop.py IMU.csv RATE_HZ OUT.csv`` (columns t,ax..mz as fuse's).
"""
import sys

import numpy as np
from ahrs.filters import Madgwick

data = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1)
t, acc, gyr, mag = data[:, 0], data[:, 1:4], data[:, 4:7], data[:, 7:10]
madgwick = Madgwick(frequency=float(sys.argv[2]), gain=0.1)
q = np.array([1.0, 0.0, 0.0, 0.0])
Q = np.empty((len(t), 4))
for k in range(len(t)):
    q = madgwick.updateMARG(q, gyr[k], acc[k], mag[k])
    Q[k] = q
np.savetxt(sys.argv[3], np.column_stack([t, Q]), fmt="%.12g", delimiter=",",
           header="t,qw,qx,qy,qz", comments="")
