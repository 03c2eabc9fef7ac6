"""cha-tf: the convolutional hierarchical autoencoder (CHA) in Keras 3 / TensorFlow."""

import re

from setuptools import setup

with open("cha_tf/__init__.py") as f:
    VERSION = re.search(r'__version__ = "([^"]+)"', f.read()).group(1)

# TensorFlow comes through an extra so that CPU-only users can take the small
# tensorflow-cpu wheel and GPU users the CUDA build; pip cannot swap one for
# the other once "tensorflow" is a hard requirement. Bounds are what was tested
# (TensorFlow 2.22, Keras 3.16, NumPy 2.4 on Python 3.11).
TF_BOUNDS = ">=2.16,<2.23"

setup(
    name="cha-tf",
    version=VERSION,
    description="Convolutional hierarchical autoencoder for human motion prediction "
                "(Li, Wang, Yang et al., The Visual Computer 2019) in Keras 3 / TensorFlow",
    long_description=open("README.md").read(),
    long_description_content_type="text/markdown",
    python_requires=">=3.9",
    packages=["cha_tf", "data_utils"],
    package_data={"data_utils": ["published_results.json"]},
    py_modules=[],
    install_requires=[
        "keras>=3.3,<3.17",
        "numpy>=1.26,<2.5",
        "h5py>=3.10,<4",
        "absl-py>=2.0,<3",
        "matplotlib>=3.8,<3.12",
        "tensorboard" + TF_BOUNDS,
    ],
    extras_require={
        "cpu": ["tensorflow-cpu" + TF_BOUNDS],
        "gpu": ["tensorflow[and-cuda]" + TF_BOUNDS],
        "tf": ["tensorflow" + TF_BOUNDS],
        "bvh": ["bvhio>=1.5,<2"],  # BVH files: cha_tf.predict, data_utils.convert
        "litert": ["ai-edge-litert>=2.1,<3"],  # LiteRT interpreter: cha_tf.litert, Forecaster
        "test": ["pytest>=7,<10", "pytest-xdist>=3.5,<4", "scipy>=1.10,<2", "bvhio>=1.5,<2",
                 "ai-edge-litert>=2.1,<3"],
    },
    license="MIT",
)
