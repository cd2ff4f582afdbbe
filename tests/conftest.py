import os

# Measure and run on one thread: the machine is small and shared, and agents time their own work.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

pytest_plugins = ["adamap.testing.fixtures"]
