//! The UDP loopback sidecar peer: the same `SafetyFilter` behind a blocking UDP socket, the way
//! a MAVLink-style integration would run it. The messages are the contract's `#[repr(C)]`
//! structs sent as bytes.

use client_sdk::{FilteredCommand, NominalCommand, VehicleState};
use leash_filter::{FilterConfig, SafetyFilter};
use std::mem::size_of;
use std::net::UdpSocket;

const REQUEST: usize = size_of::<VehicleState>() + size_of::<NominalCommand>();

fn as_bytes<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: the contract types are repr(C) structs of integers and floats with no padding
    // (pinned by client-sdk's layout tests), so every byte is initialised.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) }
}

fn from_bytes<T: Copy>(b: &[u8]) -> T {
    assert!(b.len() >= size_of::<T>());
    // SAFETY: length checked; every bit pattern is valid for these integer/float structs.
    unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) }
}

/// Serves requests on `addr` until the process is killed.
pub fn serve(addr: &str) -> anyhow::Result<()> {
    let socket = UdpSocket::bind(addr)?;
    let mut filter = SafetyFilter::new(FilterConfig::default())?;
    let mut buf = [0u8; 1024];
    loop {
        let (n, peer) = socket.recv_from(&mut buf)?;
        if n != REQUEST {
            continue;
        }
        let state: VehicleState = from_bytes(&buf[..size_of::<VehicleState>()]);
        let nominal: NominalCommand = from_bytes(&buf[size_of::<VehicleState>()..n]);
        let out = filter.filter(&state, &nominal);
        socket.send_to(as_bytes(&out), peer)?;
    }
}

/// The client side of one round trip.
#[derive(Debug)]
pub struct UdpClient {
    socket: UdpSocket,
    buf: [u8; 1024],
}

impl UdpClient {
    /// Connects to `server`.
    pub fn connect(server: &str) -> anyhow::Result<Self> {
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        socket.connect(server)?;
        socket.set_read_timeout(Some(std::time::Duration::from_millis(200)))?;
        Ok(Self {
            socket,
            buf: [0u8; 1024],
        })
    }

    /// Sends state and nominal, waits for the filtered command.
    pub fn filter(
        &mut self,
        state: &VehicleState,
        nominal: &NominalCommand,
    ) -> anyhow::Result<FilteredCommand> {
        let mut req = [0u8; REQUEST];
        req[..size_of::<VehicleState>()].copy_from_slice(as_bytes(state));
        req[size_of::<VehicleState>()..].copy_from_slice(as_bytes(nominal));
        self.socket.send(&req)?;
        let n = self.socket.recv(&mut self.buf)?;
        anyhow::ensure!(
            n == size_of::<FilteredCommand>(),
            "short UDP answer ({n} bytes)"
        );
        Ok(from_bytes(&self.buf[..n]))
    }
}
