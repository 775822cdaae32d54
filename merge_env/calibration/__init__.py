"""Calibration of the driver presets to measured merge statistics (:mod:`merge_env.calibration.fit`).

Above both the simulator (it simulates cases of candidate presets) and the data layer (it scores
them with the merge statistics of :mod:`merge_env.data.stats`), so it is neither: ``merge_env.sim``
imports neither ``data`` nor this package (docs/DESIGN.md section 9).
"""
