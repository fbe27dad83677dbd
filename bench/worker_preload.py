"""Imported once by the local pool's forkserver (:func:`bench.executor.worker_context`),
before it forks any worker: what every worker needs and costs seconds to import.

OpenBLAS starts a thread pool when numpy (or OpenCV's copy) loads; a fork keeps only the
forking thread, so the server loads them single-threaded. Workers are single-threaded
anyway (:func:`bench.executor.single_thread`): N workers use N cores.
"""

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # this server process only: workers get the parent's environment

import cv2  # noqa: F401
import torch  # noqa: F401

import bench.pair_worker
import bench.transform_base  # noqa: F401
