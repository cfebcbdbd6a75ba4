"""Runs into a folder, as plain function calls a script or the CLI makes: `driver.train_driver`, `pit.train_pit`,
`joint.train_joint`, `sweep.sweep_pit` / `sweep_driver`, and `train_all.train_all` (what `make train` runs).

Progress goes to the callbacks the caller passes (jaxrace.learn.loop's protocol); figures are drawn by a
`figures` object (jaxrace.viz.Figures) when one is given."""
