"""The commands: ``hricell`` (cli), the demo, the benchmarks, calibration, certificates,
diagnosis, the safety check, the pre-flight check and the kernels' warm-up. They run
cells and read recordings; nothing below them imports them."""
