"""A KITTI-like LiDAR simulator: HDL-64E sweeps of procedural streets with ground-truth tracks.

Entry points (autolabel.sim.simulate): ``simulate_sequence(config, seed) -> LabelledSequence`` and
``simulate_dataset(out, n_sequences, n_frames, seed)`` (the KITTI tracking layout on disk);
defaults in autolabel.sim.config.SimConfig; realism figures in autolabel.sim.realism.

Modules, bottom up: materials and mesh (surfaces), layout (road plan, terrain), world (static
scene), actors (object meshes), motion and traffic (motion models, lane platoons), junction,
population and pedestrians (who goes where), scenario (a sequence decided from its seed),
sensor (ray casting, noise, dropout, reflectance), simulate (sweeps and ground truth).
"""
