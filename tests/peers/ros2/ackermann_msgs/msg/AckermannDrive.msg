# ackermann_msgs/AckermannDrive as the F1TENTH stack uses it (radians,
# m/s, m/s^2, m/s^3); written here from the message's published field list
# so the rclpy car can read the gateway's drive topic.
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
