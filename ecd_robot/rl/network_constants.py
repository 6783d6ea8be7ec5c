"""The network's constants that a checkpoint or a run records, without torch: the application
config validates and back-fills them without importing the networks."""

INITS = ("glorot", "torch")  # Glorot-uniform kernels and zero biases (Keras), or torch's own
# Continual World's constants (Keras: tf.nn.leaky_relu's slope, LayerNormalization's epsilon,
# Dense's initialisers), the defaults.
CONTINUAL_WORLD_NETWORK = {"leaky_slope": 0.2, "layer_norm_eps": 1e-3, "init": "glorot"}
# torch's defaults, which every spec and run recorded before these fields existed was built
# with: reading such a record rebuilds them.
LEGACY_NETWORK = {"leaky_slope": 0.01, "layer_norm_eps": 1e-5, "init": "torch"}
