"""The bottom of APR Pianist: what every other package shares and nothing else defines.

OpenXR joint order (``openxr``), Shadow Hand joint/actuator/fingertip orders (``spec``), the MuJoCo
hand model and its assets (``model``, ``assets``), joint limits, forward kinematics, the 41-d APR
features, the shared constants (``constants``), topic names (``topics``), QoS profiles (``qos``)
and the node shell (``node_cli``). It imports no other APR package; capture, retarget and sim
import only this one, and learning sits on top (``tests/test_layering.py``).
"""
