//! The Robotiq FT300 ASCII stream (the URCap's TCP 63351): frames
//! `( fx , fy , fz , mx , my , mz )`, concatenated with or without line breaks. A
//! background thread keeps the latest frame and its arrival time; the driver biases the
//! reading at episode start and treats a frame older than its limit as stale.

use std::io::Read;
use std::net::{SocketAddr, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::sync::{Reader, lock, timed_out};

/// Extracts every complete frame from `buf`, leaving an incomplete tail in it. Text that is
/// not a well-formed frame of six numbers is skipped.
pub fn parse_frames(buf: &mut Vec<u8>, out: &mut Vec<[f64; 6]>) {
    let mut consumed = 0;
    loop {
        let rest = &buf[consumed..];
        let Some(open) = rest.iter().position(|b| *b == b'(') else {
            consumed = buf.len();
            break;
        };
        let Some(close_rel) = rest[open..].iter().position(|b| *b == b')') else {
            consumed += open;
            break;
        };
        let inner = &rest[open + 1..open + close_rel];
        // A '(' inside means the earlier one was garbage: restart from the inner one.
        if let Some(inner_open) = inner.iter().rposition(|b| *b == b'(') {
            consumed += open + 1 + inner_open;
            continue;
        }
        if let Some(frame) = parse_frame(inner) {
            out.push(frame);
        }
        consumed += open + close_rel + 1;
    }
    buf.drain(..consumed);
    // A stream with no frame boundary at all must not grow without bound.
    if buf.len() > 4096 {
        buf.clear();
    }
}

fn parse_frame(inner: &[u8]) -> Option<[f64; 6]> {
    let text = std::str::from_utf8(inner).ok()?;
    let mut v = [0.0; 6];
    let mut n = 0;
    for part in text.split(',') {
        if n == 6 {
            return None;
        }
        let x: f64 = part.trim().parse().ok()?;
        if !x.is_finite() {
            return None;
        }
        v[n] = x;
        n += 1;
    }
    (n == 6).then_some(v)
}

#[derive(Debug, Default)]
struct Latest {
    wrench: Option<[f64; 6]>,
    received: Option<Instant>,
    frames: u64,
    error: Option<String>,
}

/// A connected FT300 stream.
pub struct Ft300Stream {
    latest: Arc<Mutex<Latest>>,
    /// Held for its drop, which stops and joins the reader thread.
    _reader: Reader,
    bias: [f64; 3],
}

/// A force reading, or why none is usable.
#[derive(Debug, Clone, PartialEq)]
pub enum FtReading {
    /// Biased force (N) and the age of the frame.
    Fresh { force: [f64; 3], age: Duration },
    /// The last frame is older than the limit (or none arrived).
    Stale { age: Option<Duration> },
    /// The stream ended or failed.
    Lost { reason: String },
}

impl Ft300Stream {
    /// Connects and starts the reader thread.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> std::io::Result<Ft300Stream> {
        let mut stream = TcpStream::connect_timeout(&addr, timeout)?;
        stream.set_read_timeout(Some(Duration::from_millis(50)))?;
        let latest = Arc::new(Mutex::new(Latest::default()));
        let l = latest.clone();
        let reader = Reader::spawn(move |running| {
            let mut buf = Vec::with_capacity(512);
            let mut chunk = [0u8; 1024];
            let mut frames = Vec::new();
            while running() {
                match stream.read(&mut chunk) {
                    Ok(0) => {
                        lock(&l).error = Some("FT300 stream closed by the sensor".into());
                        return;
                    }
                    Ok(n) => {
                        buf.extend_from_slice(&chunk[..n]);
                        frames.clear();
                        parse_frames(&mut buf, &mut frames);
                        if let Some(last) = frames.last() {
                            let mut g = lock(&l);
                            g.wrench = Some(*last);
                            g.received = Some(Instant::now());
                            g.frames += frames.len() as u64;
                        }
                    }
                    Err(e) if timed_out(&e) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => {
                        lock(&l).error = Some(format!("FT300 stream failed: {e}"));
                        return;
                    }
                }
            }
        });
        Ok(Ft300Stream {
            latest,
            _reader: reader,
            bias: [0.0; 3],
        })
    }

    /// The latest raw wrench and its age.
    pub fn raw(&self) -> Option<([f64; 6], Duration)> {
        let g = lock(&self.latest);
        Some((g.wrench?, g.received?.elapsed()))
    }

    /// Frames received so far.
    pub fn frames(&self) -> u64 {
        lock(&self.latest).frames
    }

    /// Takes the current raw force as the zero (episode start). Needs a frame fresher than
    /// `max_age`.
    pub fn bias(&mut self, max_age: Duration) -> Result<[f64; 3], FtReading> {
        match self.raw() {
            Some((w, age)) if age <= max_age => {
                self.bias = [w[0], w[1], w[2]];
                Ok(self.bias)
            }
            Some((_, age)) => Err(FtReading::Stale { age: Some(age) }),
            None => Err(self.failure().unwrap_or(FtReading::Stale { age: None })),
        }
    }

    fn failure(&self) -> Option<FtReading> {
        lock(&self.latest)
            .error
            .clone()
            .map(|reason| FtReading::Lost { reason })
    }

    /// The biased force, if the latest frame is at most `max_age` old.
    pub fn read(&self, max_age: Duration) -> FtReading {
        if let Some(f) = self.failure() {
            return f;
        }
        match self.raw() {
            Some((w, age)) if age <= max_age => FtReading::Fresh {
                force: [
                    w[0] - self.bias[0],
                    w[1] - self.bias[1],
                    w[2] - self.bias[2],
                ],
                age,
            },
            Some((_, age)) => FtReading::Stale { age: Some(age) },
            None => FtReading::Stale { age: None },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_concatenated_split_and_garbled_frames() {
        let stream = b"( 1.00 , -2.50 , 3.25 , 0.010 , 0.020 , -0.030 )(0.5,0.5,0.5,0,0,0)\r\n\
                       junk ( 1 , 2 ) (9 , 9 , 9 , 9 , 9 , x) ( 4 , 5 , 6 , 7 , 8 , 9 )( 7 , 7";
        // One byte at a time and all at once give the same frames.
        for chunk in [1usize, stream.len()] {
            let mut buf = Vec::new();
            let mut out = Vec::new();
            for part in stream.chunks(chunk) {
                buf.extend_from_slice(part);
                parse_frames(&mut buf, &mut out);
            }
            assert_eq!(
                out,
                vec![
                    [1.0, -2.5, 3.25, 0.01, 0.02, -0.03],
                    [0.5, 0.5, 0.5, 0.0, 0.0, 0.0],
                    [4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
                ],
                "chunk {chunk}"
            );
            assert_eq!(buf, b"( 7 , 7");
        }
    }

    #[test]
    fn unterminated_garbage_is_bounded() {
        let mut buf = vec![b'x'; 10_000];
        let mut out = Vec::new();
        parse_frames(&mut buf, &mut out);
        assert!(buf.is_empty() && out.is_empty());
        let mut buf = b"(".to_vec();
        buf.extend(std::iter::repeat_n(b'1', 5000));
        parse_frames(&mut buf, &mut out);
        assert!(buf.len() <= 4096);
    }
}
