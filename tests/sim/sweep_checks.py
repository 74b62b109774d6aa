"""The tiny resilience grid shared by the sweep's tests (runs, figures, document)."""

#: a tiny grid: pd only, loss {0, 20 %}, delay {0, 100 ms}, 8 s runs, compensation off/on
TINY = dict(
    controllers=("pd",),
    loss=(0.0, 0.2),
    delay_s=(0.0, 0.1),
    duration_s=8.0,
    settle_s=4.0,
    final_window_s=2.0,
    compare_delay_compensation=True,
)
