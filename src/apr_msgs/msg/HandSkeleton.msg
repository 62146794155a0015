# One tracked hand: the 26 joints of OpenXR XR_EXT_hand_tracking, in OpenXR order
# (index i is apr_capture.hand_joints.OPENXR_JOINTS[i]: Palm, Wrist, Thumb..., Index..., ...).
# Poses are in REP-103 axes (x forward, y left, z up) of header.frame_id.

uint8 LEFT=0
uint8 RIGHT=1
uint8 NUM_JOINTS=26

# stamp = capture time on the headset clock mapped to ROS time; frame_id = tracking frame
std_msgs/Header header
# LEFT or RIGHT
uint8 handedness
# false on tracking loss: then every joint is invalid and the poses are not to be used
bool tracked
# overall tracking confidence in [0, 1] (0 when not tracked)
float32 confidence
# per-joint pose: position in metres, orientation as a unit quaternion
geometry_msgs/Pose[26] poses
# per-joint radius in metres (OpenXR XrHandJointLocationEXT.radius)
float32[26] radii
# per-joint validity (position and orientation valid and tracked)
bool[26] valid
