"""What the training loop reports besides the curve: a run stuck with nothing shaded."""

from frugal_jax.train.loop import UNSHADED_STEPS, unshaded_warning


def test_unshaded_warning_only_for_a_run_that_never_shaded():
    message = unshaded_warning(UNSHADED_STEPS, 0.0)
    assert message is not None and "weight_threshold=0" in message and f"first {UNSHADED_STEPS} steps" in message
    assert unshaded_warning(UNSHADED_STEPS, 1.0) is None  # one shaded sample: the density has a gradient
    assert unshaded_warning(UNSHADED_STEPS - 1, 0.0) is None and unshaded_warning(UNSHADED_STEPS + 1, 0.0) is None
