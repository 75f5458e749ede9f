"""Learner: resampling, GMM encoding, GMR reproduction, metrics and the demo/model store.

The modules here are pure cores (arrays in, arrays out); the Zenoh node that wraps them
lives elsewhere. Import the submodules directly (``services.learner.gmr`` ...): this
package imports nothing so that a light user does not pay for scikit-learn or matplotlib.
"""
