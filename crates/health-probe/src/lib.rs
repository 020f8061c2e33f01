//! The container health check the project's binaries run on themselves (`ems-cloud
//! healthcheck`, `ems-bus healthcheck`), so the runtime images need no curl nor a shell: one
//! `GET` over plain TCP to a service on this host; healthy means `200`. Blocking and std only,
//! so the vehicle binary can link it without the cloud's crates.

use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, TcpStream};
use std::time::Duration;

/// Why a health check failed.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    #[error("connecting to {addr}: {source}")]
    Connect {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("talking to {addr}: {source}")]
    Io {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("GET {path} on {addr} answered `{status_line}`, not 200")]
    Status {
        addr: SocketAddr,
        path: String,
        status_line: String,
    },
}

/// Where to connect for a service bound to `bind`: an unspecified address (`0.0.0.0`, `[::]`)
/// is checked on loopback.
pub fn probe_addr(bind: SocketAddr) -> SocketAddr {
    let ip = match bind.ip() {
        IpAddr::V4(ip) if ip.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(ip) if ip.is_unspecified() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        ip => ip,
    };
    SocketAddr::new(ip, bind.port())
}

/// `GET path` on `addr`; `Ok` when the answer is `200`.
pub fn probe(addr: SocketAddr, path: &str, timeout: Duration) -> Result<(), ProbeError> {
    let mut stream = TcpStream::connect_timeout(&addr, timeout)
        .map_err(|source| ProbeError::Connect { addr, source })?;
    let io = |source| ProbeError::Io { addr, source };
    stream.set_read_timeout(Some(timeout)).map_err(io)?;
    stream.set_write_timeout(Some(timeout)).map_err(io)?;
    // One write: `write!` on the bare stream would send the request in pieces, and a server
    // that reads the request line once (ems-bus's endpoint) would see only `GET `.
    let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).map_err(io)?;
    // The status line is all we need; it fits in the first read of any real answer, and a
    // longer one is not an HTTP status line.
    let mut head = Vec::with_capacity(256);
    let mut buf = [0u8; 256];
    while !head.contains(&b'\n') && head.len() < 1024 {
        let n = stream.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
    }
    let text = String::from_utf8_lossy(&head);
    let status_line = text.lines().next().unwrap_or("").trim().to_owned();
    let code = status_line.split_whitespace().nth(1);
    if status_line.starts_with("HTTP/1.") && code == Some("200") {
        Ok(())
    } else {
        Err(ProbeError::Status {
            addr,
            path: path.to_owned(),
            status_line,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    /// A one-shot server answering `answer` to the first connection; returns its address.
    fn answer_once(answer: &'static str) -> SocketAddr {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        std::thread::spawn(move || {
            if let Ok((mut s, _)) = listener.accept() {
                // Read the whole request head first: closing with unread bytes resets the
                // connection, and the reset can discard the answer before the probe reads it.
                let (mut head, mut buf) = (Vec::new(), [0u8; 1024]);
                while !head.windows(4).any(|w| w == b"\r\n\r\n") {
                    match s.read(&mut buf) {
                        Ok(0) | Err(_) => break,
                        Ok(n) => head.extend_from_slice(&buf[..n]),
                    }
                }
                let _ = s.write_all(answer.as_bytes());
            }
        });
        addr
    }

    #[test]
    fn a_200_is_healthy_and_a_503_is_not() {
        let ok = answer_once("HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\nok");
        probe(ok, "/healthz", Duration::from_secs(30)).unwrap();
        let starting = answer_once("HTTP/1.1 503 Service Unavailable\r\n\r\n");
        let e = probe(starting, "/readyz", Duration::from_secs(30)).unwrap_err();
        assert!(e.to_string().contains("HTTP/1.1 503"), "{e}");
        assert!(e.to_string().contains("/readyz"), "{e}");
    }

    #[test]
    fn nothing_listening_is_a_connect_error() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        drop(listener);
        let e = probe(addr, "/healthz", Duration::from_secs(30)).unwrap_err();
        assert!(matches!(e, ProbeError::Connect { .. }), "{e}");
    }

    #[test]
    fn unspecified_bind_addresses_are_checked_on_loopback() {
        let v4: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        assert_eq!(probe_addr(v4).to_string(), "127.0.0.1:8080");
        let v6: SocketAddr = "[::]:9000".parse().unwrap();
        assert_eq!(probe_addr(v6).to_string(), "[::1]:9000");
        let given: SocketAddr = "10.1.2.3:80".parse().unwrap();
        assert_eq!(probe_addr(given), given);
    }
}
