import jax

# References (filterpy, scipy, hand calculations) are float64; so are the exactness tests.
jax.config.update("jax_enable_x64", True)
