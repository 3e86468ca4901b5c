"""hydraulic_arc: adaptive robust motion control of a hydraulic rotary servo axis.

Implements Yu and Qi (2014), "Simplified Adaptive Robust Motion Control with Varying
Boundary Discontinuous Projection of Hydraulic Actuator". The core (this package, less
``hydraulic_arc.nodes``) never imports rclpy.
"""

__version__ = '0.1.0'
