//! The gripper pose from OptiTrack NatNet (the `natnet` crate decodes the frames), for
//! cells with motion capture. Motive's frame is taken as calibrated to the robot base
//! (set the ground plane to the base frame, Z up): positions in metres, orientation as a
//! quaternion, turned into roll/pitch/yaw for the state.

use std::net::{Ipv4Addr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Quaternion, UnitQuaternion};

use crate::sync::{Reader, lock, timed_out};

/// A gripper pose sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperPose {
    /// Position (m, base frame).
    pub position: [f64; 3],
    /// Roll, pitch, yaw (rad).
    pub rpy: [f64; 3],
}

#[derive(Default)]
struct Latest {
    pose: Option<GripperPose>,
    received: Option<Instant>,
    untracked: u64,
    error: Option<String>,
}

/// A NatNet data listener for one rigid body.
pub struct NatNetGripper {
    latest: Arc<Mutex<Latest>>,
    /// Held for its drop, which stops and joins the reader thread.
    _reader: Reader,
    local: SocketAddr,
}

impl NatNetGripper {
    /// Listens for unicast NatNet data on `interface:port` (0 = ephemeral) for rigid body
    /// `body_id`, decoding with protocol `version` (e.g. 4.1).
    pub fn listen(
        interface: Ipv4Addr,
        port: u16,
        body_id: i32,
        version: natnet::Version,
    ) -> std::io::Result<Self> {
        let decoder = natnet::Decoder::new(version).map_err(|e| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("natnet version: {e}"),
            )
        })?;
        let client = natnet::net::DataClient::bind_unicast(interface, port)?;
        client.set_read_timeout(Some(Duration::from_millis(50)))?;
        let local = client.local_addr()?;
        let latest = Arc::new(Mutex::new(Latest::default()));
        let l = latest.clone();
        let reader = Reader::spawn(move |running| {
            let mut buf = vec![0u8; natnet::net::MIN_DATA_BUFFER];
            while running() {
                let n = match client.recv(&mut buf) {
                    Ok((n, _)) => n,
                    Err(e) if timed_out(&e) => continue,
                    Err(e) => {
                        lock(&l).error = Some(format!("NatNet receive failed: {e}"));
                        return;
                    }
                };
                let Ok(decoded) = decoder.parse(&buf[..n]) else {
                    continue;
                };
                let natnet::Message::FrameOfData(frame) = decoded.message() else {
                    continue;
                };
                let Some(body) = frame.rigid_bodies.iter().find(|b| b.id == body_id) else {
                    continue;
                };
                let mut g = lock(&l);
                if !body.tracking_valid() {
                    g.untracked += 1;
                    continue;
                }
                g.pose = Some(pose_of(body));
                g.received = Some(Instant::now());
            }
        });
        Ok(Self {
            latest,
            _reader: reader,
            local,
        })
    }

    /// Where the listener is bound (to give Motive, or the emulator, as the target).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// The latest tracked pose if at most `max_age` old; otherwise why not.
    pub fn read(&self, max_age: Duration) -> Result<GripperPose, String> {
        let g = lock(&self.latest);
        if let Some(e) = &g.error {
            return Err(e.clone());
        }
        match (g.pose, g.received) {
            (Some(p), Some(t)) if t.elapsed() <= max_age => Ok(p),
            (Some(_), Some(t)) => Err(format!(
                "motion capture stale: last tracked gripper pose {} ms old ({} untracked frames)",
                t.elapsed().as_millis(),
                g.untracked
            )),
            _ => Err("motion capture: no tracked gripper pose received".into()),
        }
    }
}

fn pose_of(body: &natnet::RigidBody) -> GripperPose {
    let [x, y, z, w] = body.orientation.map(f64::from);
    let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    let (roll, pitch, yaw) = q.euler_angles();
    GripperPose {
        position: body.position.map(f64::from),
        rpy: [roll, pitch, yaw],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::UdpSocket;

    #[test]
    fn decodes_synthetic_frames_and_detects_dropout_and_staleness() {
        let g = NatNetGripper::listen(Ipv4Addr::LOCALHOST, 0, 3, natnet::Version::V4_1).unwrap();
        let target = g.local_addr();
        let server = natnet::SyntheticServer::new(natnet::Version::V4_1, 1_000_000);
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        // Yaw of 0.5 rad about z.
        let (s, c) = (0.25f32.sin(), 0.25f32.cos());
        let body = natnet::PlannedBody::tracked(3, [0.1, -0.2, 0.3], [0.0, 0.0, s, c]);
        let other = natnet::PlannedBody::tracked(9, [9.0, 9.0, 9.0], [0.0, 0.0, 0.0, 1.0]);
        let deadline = Instant::now() + Duration::from_secs(2);
        let pose = loop {
            tx.send_to(&server.datagram(1, 0.0, &[other, body]).unwrap(), target)
                .unwrap();
            std::thread::sleep(Duration::from_millis(10));
            if let Ok(p) = g.read(Duration::from_millis(500)) {
                break p;
            }
            assert!(Instant::now() < deadline, "no pose decoded");
        };
        assert!((pose.position[0] - 0.1).abs() < 1e-6 && (pose.position[2] - 0.3).abs() < 1e-6);
        assert!((pose.rpy[2] - 0.5).abs() < 1e-5, "{pose:?}");
        // Dropouts do not refresh the pose: it goes stale.
        for k in 0..5 {
            tx.send_to(
                &server
                    .datagram(2 + k, 0.0, &[natnet::PlannedBody::dropout(3)])
                    .unwrap(),
                target,
            )
            .unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        let err = g.read(Duration::from_millis(50)).unwrap_err();
        assert!(err.contains("stale"), "{err}");
    }
}
