//! The blocking RTDE client over the codec of [`super`]: connection, protocol
//! negotiation, recipes, start/pause, and the started session handed to a reader thread
//! ([`RtdeStream`]).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use super::{
    FrameDecoder, PROTOCOL_VERSION, Packet, Recipe, RtdeError, Value, decode_data_package,
    encode_packet, encode_setup_outputs, encode_text_message, kind, parse_setup_reply,
    parse_text_message, protocol,
};
use crate::sync::{Reader, lock, timed_out};

/// Controller software version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerVersion {
    pub major: u32,
    pub minor: u32,
    pub bugfix: u32,
    pub build: u32,
}

/// A decoded output data package.
#[derive(Debug, Clone, PartialEq)]
pub struct DataPackage {
    pub recipe_id: u8,
    pub values: Vec<Value>,
    /// When the package arrived (client clock).
    pub received: Instant,
}

/// A blocking RTDE client over one TCP connection.
#[derive(Debug)]
pub struct RtdeClient {
    stream: TcpStream,
    decoder: FrameDecoder,
    protocol_version: u16,
    outputs: Vec<Recipe>,
    /// Text messages the controller sent, oldest first (drained by the caller).
    pub messages: Vec<(String, String, u8)>,
    read_buf: Vec<u8>,
}

impl RtdeClient {
    /// Connects with a timeout; no protocol exchange yet.
    pub fn connect(addr: impl ToSocketAddrs, timeout: Duration) -> Result<Self, RtdeError> {
        let addrs: Vec<SocketAddr> = addr.to_socket_addrs()?.collect();
        let mut last = None;
        for a in addrs {
            match TcpStream::connect_timeout(&a, timeout) {
                Ok(stream) => {
                    stream.set_nodelay(true)?;
                    return Ok(Self {
                        stream,
                        decoder: FrameDecoder::new(),
                        protocol_version: 1,
                        outputs: Vec::new(),
                        messages: Vec::new(),
                        read_buf: vec![0; 4096],
                    });
                }
                Err(e) => last = Some(e),
            }
        }
        Err(last.map_or_else(|| protocol("address resolved to nothing"), RtdeError::Io))
    }

    fn send(&mut self, kind: u8, payload: &[u8]) -> Result<(), RtdeError> {
        let bytes = encode_packet(kind, payload)?;
        self.stream.write_all(&bytes)?;
        Ok(())
    }

    /// Reads until a packet arrives or `deadline` passes.
    fn read_packet(&mut self, deadline: Instant, what: &str) -> Result<Packet, RtdeError> {
        loop {
            if let Some(p) = self.decoder.next_packet()? {
                return Ok(p);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(RtdeError::Timeout {
                    what: what.to_string(),
                });
            }
            self.stream.set_read_timeout(Some(deadline - now))?;
            match self.stream.read(&mut self.read_buf) {
                Ok(0) => return Err(RtdeError::Closed),
                Ok(n) => {
                    let (buf, dec) = (&self.read_buf[..n], &mut self.decoder);
                    dec.push(buf);
                }
                Err(e) if timed_out(&e) => {
                    return Err(RtdeError::Timeout {
                        what: what.to_string(),
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// Sends a request and waits for the reply of the same type, keeping text messages
    /// and skipping data packages that arrive in between.
    fn request(
        &mut self,
        kind: u8,
        payload: &[u8],
        timeout: Duration,
    ) -> Result<Vec<u8>, RtdeError> {
        self.send(kind, payload)?;
        let deadline = Instant::now() + timeout;
        let what = format!("the reply to '{}'", kind as char);
        loop {
            let p = self.read_packet(deadline, &what)?;
            if p.kind == kind {
                return Ok(p.payload);
            }
            if p.kind == kind::TEXT_MESSAGE
                && let Ok(m) = parse_text_message(&p.payload)
            {
                self.messages.push(m);
            }
        }
    }

    /// Asks for protocol version 2; errors if refused.
    pub fn negotiate_protocol_version(&mut self, timeout: Duration) -> Result<(), RtdeError> {
        let reply = self.request(
            kind::REQUEST_PROTOCOL_VERSION,
            &PROTOCOL_VERSION.to_be_bytes(),
            timeout,
        )?;
        if reply.first() != Some(&1) {
            return Err(RtdeError::Refused {
                what: format!("protocol version {PROTOCOL_VERSION}"),
            });
        }
        self.protocol_version = PROTOCOL_VERSION;
        Ok(())
    }

    pub fn controller_version(
        &mut self,
        timeout: Duration,
    ) -> Result<ControllerVersion, RtdeError> {
        let r = self.request(kind::GET_URCONTROL_VERSION, &[], timeout)?;
        if r.len() != 16 {
            return Err(protocol(format!(
                "controller version reply has {} bytes, not 16",
                r.len()
            )));
        }
        let u = |i: usize| u32::from_be_bytes([r[i], r[i + 1], r[i + 2], r[i + 3]]);
        Ok(ControllerVersion {
            major: u(0),
            minor: u(4),
            bugfix: u(8),
            build: u(12),
        })
    }

    /// Sends a text message to the controller log.
    pub fn send_text_message(
        &mut self,
        message: &str,
        source: &str,
        lvl: u8,
    ) -> Result<(), RtdeError> {
        self.send(
            kind::TEXT_MESSAGE,
            &encode_text_message(message, source, lvl),
        )
    }

    /// Sets up an output recipe at `frequency` Hz.
    pub fn setup_outputs(
        &mut self,
        frequency: f64,
        names: &[&str],
        timeout: Duration,
    ) -> Result<Recipe, RtdeError> {
        let payload = encode_setup_outputs(self.protocol_version, frequency, names);
        let reply = self.request(kind::SETUP_OUTPUTS, &payload, timeout)?;
        let recipe = parse_setup_reply(&reply, names)?;
        self.outputs.push(recipe.clone());
        Ok(recipe)
    }

    /// Sets up an input recipe (registers the client will write).
    pub fn setup_inputs(&mut self, names: &[&str], timeout: Duration) -> Result<Recipe, RtdeError> {
        let payload = names.join(",").into_bytes();
        let reply = self.request(kind::SETUP_INPUTS, &payload, timeout)?;
        parse_setup_reply(&reply, names)
    }

    pub fn start(&mut self, timeout: Duration) -> Result<(), RtdeError> {
        self.control(kind::START, "start", timeout)
    }

    pub fn pause(&mut self, timeout: Duration) -> Result<(), RtdeError> {
        self.control(kind::PAUSE, "pause", timeout)
    }

    /// Sends the payload-less request `k`; the controller's reply byte 1 accepts it.
    fn control(&mut self, k: u8, what: &str, timeout: Duration) -> Result<(), RtdeError> {
        let r = self.request(k, &[], timeout)?;
        if r.first() != Some(&1) {
            return Err(RtdeError::Refused { what: what.into() });
        }
        Ok(())
    }

    /// Writes an input data package; the value types must match the recipe.
    pub fn send_inputs(&mut self, recipe: &Recipe, values: &[Value]) -> Result<(), RtdeError> {
        let package = recipe.encode_inputs(values)?;
        self.send(kind::DATA_PACKAGE, &package)
    }

    /// Waits for the next output data package (skipping text messages) until `timeout`.
    pub fn receive(&mut self, timeout: Duration) -> Result<DataPackage, RtdeError> {
        let deadline = Instant::now() + timeout;
        loop {
            let p = self.read_packet(deadline, "a data package")?;
            match p.kind {
                kind::DATA_PACKAGE => {
                    let id = p.payload.first().copied().unwrap_or(0);
                    let Some(recipe) = self.outputs.iter().find(|r| r.id == id) else {
                        return Err(protocol(format!("data package for unknown recipe {id}")));
                    };
                    let (recipe_id, values) = decode_data_package(&p.payload, &recipe.types)?;
                    return Ok(DataPackage {
                        recipe_id,
                        values,
                        received: Instant::now(),
                    });
                }
                kind::TEXT_MESSAGE => {
                    if let Ok(m) = parse_text_message(&p.payload) {
                        self.messages.push(m);
                    }
                }
                _ => {}
            }
        }
    }

    /// A handle to shut the connection down from another thread.
    pub fn try_clone_stream(&self) -> std::io::Result<TcpStream> {
        self.stream.try_clone()
    }
}

/// What the reader thread of an [`RtdeStream`] last saw.
#[derive(Debug, Default)]
struct StreamLatest {
    latest: Option<DataPackage>,
    error: Option<String>,
    packages: u64,
}

/// A started RTDE session split in two: a reader thread keeps the newest output package
/// (the controller sends at its full rate; only the newest matters to a 5 Hz driver) and
/// the caller writes input packages.
#[derive(Debug)]
pub struct RtdeStream {
    writer: TcpStream,
    shared: std::sync::Arc<std::sync::Mutex<StreamLatest>>,
    reader: Reader,
}

impl RtdeClient {
    /// Hands the (started) connection to a reader thread.
    pub fn into_stream(self) -> Result<RtdeStream, RtdeError> {
        let writer = self.stream.try_clone()?;
        let shared = std::sync::Arc::new(std::sync::Mutex::new(StreamLatest::default()));
        let sh = shared.clone();
        let mut client = self;
        let reader = Reader::spawn(move |running| {
            while running() {
                match client.receive(Duration::from_millis(50)) {
                    Ok(p) => {
                        let mut g = lock(&sh);
                        g.latest = Some(p);
                        g.packages += 1;
                    }
                    Err(RtdeError::Timeout { .. }) => {}
                    Err(e) => {
                        lock(&sh).error = Some(e.to_string());
                        return;
                    }
                }
            }
        });
        Ok(RtdeStream {
            writer,
            shared,
            reader,
        })
    }
}

impl RtdeStream {
    /// The newest output package.
    pub fn latest(&self) -> Option<DataPackage> {
        lock(&self.shared).latest.clone()
    }

    /// Why the reader stopped, if it did (connection closed, protocol error).
    pub fn error(&self) -> Option<String> {
        lock(&self.shared).error.clone()
    }

    /// Output packages received so far.
    pub fn packages(&self) -> u64 {
        lock(&self.shared).packages
    }

    /// Writes an input package; the value types must match the recipe.
    pub fn send_inputs(&mut self, recipe: &Recipe, values: &[Value]) -> Result<(), RtdeError> {
        let package = recipe.encode_inputs(values)?;
        let bytes = encode_packet(kind::DATA_PACKAGE, &package)?;
        self.writer.write_all(&bytes)?;
        Ok(())
    }
}

impl Drop for RtdeStream {
    /// Stops the reader, then closes the socket under it; dropping the reader joins it.
    fn drop(&mut self) {
        self.reader.stop();
        let _ = self.writer.shutdown(std::net::Shutdown::Both);
    }
}
