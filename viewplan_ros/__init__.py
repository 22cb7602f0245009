"""viewplan_ros: on-line viewpoint and motion planning under uncertainty (Moon, Miura, Shirai).

The modules directly in this package, except the ``*_node`` modules and ``bringup``, form the
algorithm library: plain, typed Python over numpy that imports no rclpy.
"""

__version__ = '0.1.0'
