"""Print one sample of each vehicle-link message type as Cyclone DDS encodes
it (XCDR1 little endian, 4-byte encapsulation header first), one
`name hex` line each; drivers/tests/ros2_msgs.rs builds the same values in
Rust and compares."""
from ros2_types import *


def header(sec, nsec, frame):
    return Header_(stamp=Time_(sec=sec, nanosec=nsec), frame_id=frame)


samples = {
    "drive": AckermannDriveStamped_(
        header=header(12, 345, "base_link"),
        drive=AckermannDrive_(steering_angle=0.25, speed=-1.5, acceleration=2.0)),
    "bool": Bool_(data=True),
    "imu": Imu_(
        header=header(7, 8, "imu"),
        orientation=Quaternion_(0.0, 0.0, 0.0, 1.0),
        orientation_covariance=[-1.0] + [0.0] * 8,
        angular_velocity=Vector3_(0.01, -0.02, 0.5),
        angular_velocity_covariance=[float(i) for i in range(9)],
        linear_acceleration=Vector3_(0.1, 0.2, 9.81),
        linear_acceleration_covariance=[0.0] * 9),
    "scan": LaserScan_(
        header=header(3, 4, "laser"),
        angle_min=-3.0, angle_max=3.0, angle_increment=1.5, time_increment=0.0001,
        scan_time=0.1, range_min=0.15, range_max=12.0,
        ranges=[1.0, 2.5, 12.5, 0.5, 4.0], intensities=[]),
    "odom": Odometry_(
        header=header(5, 6, "odom"), child_frame_id="base_link",
        pose=PoseWithCovariance_(
            pose=Pose_(position=Point_(1.0, 2.0, 0.0), orientation=Quaternion_(0.0, 0.0, 0.1, 0.99)),
            covariance=[float(i) / 10 for i in range(36)]),
        twist=TwistWithCovariance_(
            twist=Twist_(linear=Vector3_(0.75, 0.0, 0.0), angular=Vector3_(0.0, 0.0, 0.2)),
            covariance=[0.0] * 36)),
    "range": Range_(
        header=header(9, 10, "sonar_front"), radiation_type=0, field_of_view=0.5,
        min_range=0.02, max_range=4.0, range=1.25),
    "image": CompressedImage_(
        header=header(11, 12, "camera"), format="jpeg",
        data=[0xFF, 0xD8, 0x01, 0x02, 0x03, 0xFF, 0xD9]),
}

for name, msg in samples.items():
    print(name, msg.serialize().hex())
