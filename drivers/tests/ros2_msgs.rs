//! The message types against an independent encoder: Eclipse Cyclone DDS's
//! Python IDL serializer (`tests/peers/ros2/fixtures.py`) encodes the same values;
//! our CDR must be the same bytes, and decode back to the same values.

use e2e::ros2 as support;

use drivers::ros2::msgs::*;
use std::collections::HashMap;
use std::process::Command;

fn header(sec: i32, nanosec: u32, frame: &str) -> Header {
    Header {
        stamp: Time { sec, nanosec },
        frame_id: frame.into(),
    }
}

fn cyclone_bytes() -> Option<HashMap<String, Vec<u8>>> {
    let py = support::python()?;
    let out = Command::new(py)
        .arg(support::peer_dir().join("fixtures.py"))
        .current_dir(support::peer_dir())
        .output()
        .expect("run fixtures.py");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).expect("utf-8");
    Some(
        text.lines()
            .filter_map(|l| l.split_once(' '))
            .map(|(k, hex)| {
                let bytes = (0..hex.len())
                    .step_by(2)
                    .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
                    .collect();
                (k.to_string(), bytes)
            })
            .collect(),
    )
}

fn check<T>(name: &str, ours: &T, theirs: &HashMap<String, Vec<u8>>)
where
    T: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
{
    let want = &theirs[name];
    let got = to_cdr(ours).expect("encode");
    assert_eq!(&got, want, "{name}: our CDR differs from Cyclone's");
    let back: T = from_cdr(want).expect("decode Cyclone's bytes");
    assert_eq!(
        &back, ours,
        "{name}: Cyclone's bytes decode to another value"
    );
}

#[test]
fn every_type_matches_cyclone_dds_byte_for_byte() {
    let Some(theirs) = cyclone_bytes() else {
        return;
    };
    check(
        "drive",
        &AckermannDriveStamped {
            header: header(12, 345, "base_link"),
            drive: AckermannDrive {
                steering_angle: 0.25,
                speed: -1.5,
                acceleration: 2.0,
                ..AckermannDrive::default()
            },
        },
        &theirs,
    );
    check("bool", &Bool { data: true }, &theirs);
    let mut avc = [0.0; 9];
    for (i, x) in avc.iter_mut().enumerate() {
        *x = i as f64;
    }
    let mut oc = [0.0; 9];
    oc[0] = -1.0;
    check(
        "imu",
        &Imu {
            header: header(7, 8, "imu"),
            orientation: Quaternion::default(),
            orientation_covariance: oc,
            angular_velocity: Vector3 {
                x: 0.01,
                y: -0.02,
                z: 0.5,
            },
            angular_velocity_covariance: avc,
            linear_acceleration: Vector3 {
                x: 0.1,
                y: 0.2,
                z: 9.81,
            },
            linear_acceleration_covariance: [0.0; 9],
        },
        &theirs,
    );
    check(
        "scan",
        &LaserScan {
            header: header(3, 4, "laser"),
            angle_min: -3.0,
            angle_max: 3.0,
            angle_increment: 1.5,
            time_increment: 0.0001,
            scan_time: 0.1,
            range_min: 0.15,
            range_max: 12.0,
            ranges: vec![1.0, 2.5, 12.5, 0.5, 4.0],
            intensities: vec![],
        },
        &theirs,
    );
    check(
        "image",
        &CompressedImage {
            header: header(11, 12, "camera"),
            format: "jpeg".into(),
            data: Bytes(vec![0xFF, 0xD8, 0x01, 0x02, 0x03, 0xFF, 0xD9]),
        },
        &theirs,
    );
    let mut cov = [0.0; 36];
    for (i, x) in cov.iter_mut().enumerate() {
        *x = i as f64 / 10.0;
    }
    check(
        "odom",
        &Odometry {
            header: header(5, 6, "odom"),
            child_frame_id: "base_link".into(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point {
                        x: 1.0,
                        y: 2.0,
                        z: 0.0,
                    },
                    orientation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: 0.1,
                        w: 0.99,
                    },
                },
                covariance: Covariance6(cov),
            },
            twist: TwistWithCovariance {
                twist: Twist {
                    linear: Vector3 {
                        x: 0.75,
                        ..Vector3::default()
                    },
                    angular: Vector3 {
                        z: 0.2,
                        ..Vector3::default()
                    },
                },
                covariance: Covariance6::default(),
            },
        },
        &theirs,
    );
    check(
        "range",
        &Range {
            header: header(9, 10, "sonar_front"),
            radiation_type: 0,
            field_of_view: 0.5,
            min_range: 0.02,
            max_range: 4.0,
            range: 1.25,
        },
        &theirs,
    );
}

#[test]
fn truncated_or_foreign_payloads_are_errors_not_panics() {
    let good = to_cdr(&Imu::default()).expect("encode");
    for cut in [0, 2, 4, 10, good.len() - 1] {
        assert!(from_cdr::<Imu>(&good[..cut]).is_err(), "cut at {cut}");
    }
    let mut be = good.clone();
    be[1] = 0x00;
    assert!(matches!(
        from_cdr::<Imu>(&be),
        Err(CdrError::Encapsulation(_))
    ));
    // A sequence length far beyond the payload.
    let mut scan = to_cdr(&LaserScan::default()).expect("encode");
    let n = scan.len();
    scan[n - 8..n - 4].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(from_cdr::<LaserScan>(&scan).is_err());
}

/// One definition, two encoders: the recorder's (`ros_msgs::Message`, its
/// own CDR writer) and the link's (serde through RustDDS's CDR) give the same
/// bytes for the types both use.
#[test]
fn the_recorders_encoder_and_the_links_agree_byte_for_byte() {
    use ros_msgs::CdrWriter;
    fn same<T: ros_msgs::Message + serde::Serialize>(m: &T) {
        let mut w = CdrWriter::new();
        let ours = m.encode(&mut w).to_vec();
        let theirs = to_cdr(m).expect("serde CDR");
        assert_eq!(ours, theirs, "{}", T::NAME);
    }
    let h = header(3, 500, "base_link");
    same(&AckermannDriveStamped {
        header: h.clone(),
        drive: AckermannDrive {
            steering_angle: -0.1,
            speed: 1.5,
            ..AckermannDrive::default()
        },
    });
    same(&Imu {
        header: h.clone(),
        linear_acceleration: Vector3 {
            x: 0.1,
            y: -0.2,
            z: 9.81,
        },
        orientation_covariance: [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ..Imu::default()
    });
    same(&Range {
        header: h.clone(),
        radiation_type: 0,
        field_of_view: 0.5,
        min_range: 0.02,
        max_range: 4.0,
        range: 1.25,
    });
    same(&CompressedImage {
        header: h.clone(),
        format: "jpeg".into(),
        data: Bytes((0..=255).collect()),
    });
    same(&LaserScan {
        header: h,
        angle_min: -3.1,
        angle_max: 3.1,
        angle_increment: 0.0174,
        range_min: 0.15,
        range_max: 12.0,
        ranges: vec![1.0, 2.0, f32::INFINITY],
        ..LaserScan::default()
    });
}
