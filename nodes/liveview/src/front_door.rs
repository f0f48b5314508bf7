//! The live view's public port, which speaks both names of Foxglove's WebSocket protocol.
//!
//! The `foxglove` SDK's server negotiates only `foxglove.sdk.v1` (and `.v1.1`); Foxglove's own
//! `@foxglove/ws-protocol` client, Lichtblick (the open-source Foxglove fork) and older Foxglove
//! Studio releases offer the classic `foxglove.websocket.v1`, the same protocol under its first
//! name, and are refused at the handshake. This listener takes every connection, and when a
//! client offers `foxglove.websocket.v1` but no `foxglove.sdk.*`, it renames the offer on the
//! way in and the server's answer on the way out; after the handshake it only copies bytes. So
//! every viewer is served by the one SDK server (one code path for the channels, the
//! parameters and the views), which listens on a loopback port of its own.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// The subprotocol the SDK server negotiates, and the classic name of the same protocol.
pub const SDK_V1: &str = "foxglove.sdk.v1";
pub const WEBSOCKET_V1: &str = "foxglove.websocket.v1";

/// A handshake's head larger than this is refused (a browser's is about 1 KB).
const MAX_HEAD: usize = 16 * 1024;
/// How long a client may take to send its handshake.
const HEAD_TIMEOUT: Duration = Duration::from_secs(10);

/// Accepts viewers on `listener` and hands each to the SDK server at `server` until `stop`.
pub fn spawn(
    listener: TcpListener,
    server: SocketAddr,
    stop: Arc<AtomicBool>,
) -> io::Result<JoinHandle<()>> {
    listener.set_nonblocking(true)?;
    std::thread::Builder::new()
        .name("liveview-door".into())
        .spawn(move || {
            while !stop.load(Ordering::SeqCst) {
                match listener.accept() {
                    Ok((client, peer)) => {
                        let spawned = std::thread::Builder::new()
                            .name("liveview-viewer".into())
                            .spawn(move || {
                                if let Err(e) = serve(client, server) {
                                    tracing::debug!(%peer, "viewer connection ended: {e}");
                                }
                            });
                        if let Err(e) = spawned {
                            tracing::warn!(%peer, "no thread for a viewer: {e}");
                        }
                    }
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    Err(e) => {
                        tracing::warn!("live view listener: {e}");
                        std::thread::sleep(Duration::from_millis(100));
                    }
                }
            }
        })
}

/// One viewer: the handshake, renamed where it needs to be, then bytes both ways.
fn serve(mut client: TcpStream, server: SocketAddr) -> io::Result<()> {
    client.set_nonblocking(false)?;
    client.set_nodelay(true)?;
    client.set_read_timeout(Some(HEAD_TIMEOUT))?;
    let (head, rest) = read_head(&mut client)?;
    let classic = offers_only_classic(&head);
    let head = if classic {
        rename_protocol(&head, WEBSOCKET_V1, SDK_V1)
    } else {
        head
    };
    let mut upstream = TcpStream::connect(server)?;
    upstream.set_nodelay(true)?;
    upstream.set_read_timeout(Some(HEAD_TIMEOUT))?;
    upstream.write_all(head.as_bytes())?;
    upstream.write_all(&rest)?;
    let (answer, rest) = read_head(&mut upstream)?;
    let answer = if classic {
        rename_protocol(&answer, SDK_V1, WEBSOCKET_V1)
    } else {
        answer
    };
    client.write_all(answer.as_bytes())?;
    client.write_all(&rest)?;
    client.set_read_timeout(None)?;
    upstream.set_read_timeout(None)?;
    let (mut from_client, mut to_server) = (client.try_clone()?, upstream.try_clone()?);
    let inbound = std::thread::Builder::new()
        .name("liveview-viewer-in".into())
        .spawn(move || {
            let _ = io::copy(&mut from_client, &mut to_server);
            let _ = to_server.shutdown(Shutdown::Write);
        })?;
    let _ = io::copy(&mut upstream, &mut client);
    // The server closed (the session ended, or it dropped the viewer): so does the viewer.
    let _ = client.shutdown(Shutdown::Both);
    let _ = upstream.shutdown(Shutdown::Both);
    let _ = inbound.join();
    Ok(())
}

/// Reads an HTTP head (through the blank line) and whatever came after it in the same reads.
fn read_head(s: &mut TcpStream) -> io::Result<(String, Vec<u8>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            let head = String::from_utf8(buf).map_err(|_| {
                io::Error::new(io::ErrorKind::InvalidData, "handshake is not UTF-8")
            })?;
            return Ok((head, rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("handshake over {MAX_HEAD} bytes"),
            ));
        }
        let n = s.read(&mut chunk)?;
        if n == 0 {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "closed during the handshake",
            ));
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// The subprotocols a head's `Sec-WebSocket-Protocol` lines name.
fn offered(head: &str) -> Vec<&str> {
    head.split("\r\n")
        .filter_map(|line| line.split_once(':'))
        .filter(|(name, _)| name.trim().eq_ignore_ascii_case("sec-websocket-protocol"))
        .flat_map(|(_, value)| value.split(',').map(str::trim))
        .collect()
}

/// Whether a client offers the classic name and none the SDK server knows itself.
fn offers_only_classic(head: &str) -> bool {
    let o = offered(head);
    o.contains(&WEBSOCKET_V1) && !o.iter().any(|p| p.starts_with("foxglove.sdk."))
}

/// `from` renamed `to` in the `Sec-WebSocket-Protocol` lines of a head (nowhere else).
fn rename_protocol(head: &str, from: &str, to: &str) -> String {
    head.split("\r\n")
        .map(|line| match line.split_once(':') {
            Some((name, value)) if name.trim().eq_ignore_ascii_case("sec-websocket-protocol") => {
                let renamed: Vec<&str> = value
                    .split(',')
                    .map(str::trim)
                    .map(|p| if p == from { to } else { p })
                    .collect();
                format!("{name}: {}", renamed.join(", "))
            }
            _ => line.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\r\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    const CLASSIC: &str = "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\n\
        Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nsec-websocket-protocol: foxglove.websocket.v1\r\n\r\n";

    #[test]
    fn only_a_classic_offer_is_renamed() {
        assert!(offers_only_classic(CLASSIC));
        let renamed = rename_protocol(CLASSIC, WEBSOCKET_V1, SDK_V1);
        assert_eq!(offered(&renamed), [SDK_V1]);
        assert!(renamed.ends_with("\r\n\r\n"), "{renamed:?}");
        assert!(renamed.contains("Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ=="));
        // A client that offers the SDK's names as well picks those itself.
        let both = CLASSIC.replace(
            "foxglove.websocket.v1",
            "foxglove.websocket.v1, foxglove.sdk.v1",
        );
        assert!(!offers_only_classic(&both));
        assert!(!offers_only_classic(
            "GET / HTTP/1.1\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        ));
        assert!(!offers_only_classic("GET / HTTP/1.1\r\nHost: x\r\n\r\n"));
        // The server's answer is renamed back.
        let answer =
            "HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n";
        assert_eq!(
            offered(&rename_protocol(answer, SDK_V1, WEBSOCKET_V1)),
            [WEBSOCKET_V1]
        );
    }
}
