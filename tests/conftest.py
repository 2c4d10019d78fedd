"""Shared test settings: float32 JAX on the CPU, a persistent compilation cache for speed, a per-module
scene cache."""

import importlib.util
import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
#: The suite is bound by XLA's compile time (tiny shapes, few steps): LLVM's cheapest optimisation level
#: compiles a training step in about 60 % of the time. It may sum in another order, so tests that compare
#: two computations keep tolerances above float32 reordering. Set here, before jax loads, so the CLI,
#: sweep, notebook and sharded-method processes the tests start inherit it.
TEST_XLA_FLAGS = ("--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true")
os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""),
                                    *(f for f in TEST_XLA_FLAGS if f not in os.environ.get("XLA_FLAGS", ""))]).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

#: The persistent compilation cache of this test process and the processes it starts. make test gives each
#: of its parallel lanes its own (FRUGAL_JAX_TEST_CACHE): XLA aborts when it reads an entry another
#: process is still writing.
TEST_CACHE = os.environ.setdefault("FRUGAL_JAX_TEST_CACHE",
                                   os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".jax_cache")))
jax.config.update("jax_compilation_cache_dir", TEST_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """A module's FRUGAL_JAX_CACHE (for modules that ask for it), so built-in scenes never land in the
    home folder."""
    path = tmp_path_factory.mktemp("cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FRUGAL_JAX_CACHE", str(path))
        yield path


@pytest.fixture(scope="session")
def user_terms():
    """``tests/user_terms.py``: a user's loss terms of each kind, the arrays they read and their checks."""
    spec = importlib.util.spec_from_file_location("frugal_jax_tests_user_terms",
                                                  os.path.join(os.path.dirname(__file__), "user_terms.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # before running it: dataclasses look their module up there
    spec.loader.exec_module(module)
    return module
