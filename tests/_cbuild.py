"""The tests' C builder is the product's (host_sim.cbuild); kept as a name for old imports."""
from host_sim.cbuild import build_cffi, build_dir, build_exe, compiler_id  # noqa: F401

__all__ = ["build_cffi", "build_exe", "build_dir", "compiler_id"]
