"""Training engine behind ``train.py``: the loop (`loop`), optimiser groups and schedules
(`optim`), process groups and samplers (`distributed`), TensorBoard logging (`logger`),
seeding and RNG state (`seed`), config checks (`config`)."""
