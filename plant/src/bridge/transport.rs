//! Byte streams to the device: TCP or a raw 8N1 serial port, with precise waits.

use std::io::{self, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use super::*;

/// Outcome of one bounded read.
pub(super) enum ReadOutcome {
    Data(usize),
    Idle,
    Closed,
}

/// An open byte stream to the device.
pub(super) trait Conn: Send {
    /// Read what is there, waiting at most `timeout`.
    fn read_for(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<ReadOutcome>;
    /// Write all of `bytes` within the connection's write bound.
    fn write_frame(&mut self, bytes: &[u8]) -> io::Result<()>;
}

/// Wait up to `timeout` for `events` on `fd`, with nanosecond resolution:
/// `ppoll` sleeps on an hrtimer, whereas a socket's `SO_RCVTIMEO` is rounded
/// up to whole jiffies (several ms), which would make the keep-alives late.
/// `Ok(0)` on timeout or EINTR.
pub(super) fn poll_fd(
    fd: libc::c_int,
    events: libc::c_short,
    timeout: Duration,
) -> io::Result<libc::c_short> {
    let mut pfd = libc::pollfd {
        fd,
        events,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(3600) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, count 1, a valid timespec, no signal mask.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if rc < 0 {
        let e = io::Error::last_os_error();
        if e.kind() == io::ErrorKind::Interrupted {
            return Ok(0);
        }
        return Err(e);
    }
    Ok(pfd.revents)
}

/// A non-blocking descriptor (a TCP socket or a tty) read and written with
/// `ppoll` waits.
pub(super) struct FdConn<T> {
    pub(super) io: T,
    pub(super) write_timeout: Duration,
}

/// A non-blocking read or write that found nothing to do yet, or a signal
/// that interrupted it: not a fault of the link.
fn try_again(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

impl<T: Read + Write + std::os::unix::io::AsRawFd + Send> Conn for FdConn<T> {
    fn read_for(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<ReadOutcome> {
        let rev = poll_fd(self.io.as_raw_fd(), libc::POLLIN, timeout)?;
        if rev & libc::POLLNVAL != 0 {
            return Ok(ReadOutcome::Closed);
        }
        if rev & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) == 0 {
            return Ok(ReadOutcome::Idle);
        }
        match self.io.read(buf) {
            Ok(0) => Ok(ReadOutcome::Closed),
            Ok(n) => Ok(ReadOutcome::Data(n)),
            Err(e) if try_again(&e) => Ok(ReadOutcome::Idle),
            Err(e) if e.raw_os_error() == Some(libc::EIO) => Ok(ReadOutcome::Closed),
            Err(e) => Err(e),
        }
    }

    fn write_frame(&mut self, mut bytes: &[u8]) -> io::Result<()> {
        let deadline = Instant::now() + self.write_timeout;
        while !bytes.is_empty() {
            match self.io.write(bytes) {
                Ok(0) => return Err(io::Error::new(io::ErrorKind::WriteZero, "wrote 0 bytes")),
                Ok(n) => bytes = &bytes[n..],
                Err(e) if try_again(&e) => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Err(io::Error::new(io::ErrorKind::TimedOut, "write timed out"));
                    }
                    poll_fd(self.io.as_raw_fd(), libc::POLLOUT, left)?;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

pub(super) fn connect_tcp(addr: &str, t: &LinkTiming) -> io::Result<Box<dyn Conn>> {
    let mut last = io::Error::new(io::ErrorKind::NotFound, "address resolves to nothing");
    for a in addr.to_socket_addrs()? {
        match TcpStream::connect_timeout(&a, t.io_timeout) {
            Ok(s) => {
                s.set_nodelay(true)?;
                s.set_nonblocking(true)?;
                return Ok(Box::new(FdConn {
                    io: s,
                    write_timeout: t.io_timeout,
                }));
            }
            Err(e) => last = e,
        }
    }
    Err(last)
}

pub(super) fn baud_constant(baud: u32) -> Option<libc::speed_t> {
    Some(match baud {
        1200 => libc::B1200,
        2400 => libc::B2400,
        4800 => libc::B4800,
        9600 => libc::B9600,
        19200 => libc::B19200,
        38400 => libc::B38400,
        57600 => libc::B57600,
        115200 => libc::B115200,
        230400 => libc::B230400,
        460800 => libc::B460800,
        500000 => libc::B500000,
        921600 => libc::B921600,
        1000000 => libc::B1000000,
        2000000 => libc::B2000000,
        _ => return None,
    })
}

/// The baud rates `--baud` accepts.
pub const BAUD_RATES: &[u32] = &[
    1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000,
    2000000,
];

pub(super) fn connect_serial(
    path: &std::path::Path,
    baud: u32,
    t: &LinkTiming,
) -> io::Result<Box<dyn Conn>> {
    use std::os::unix::fs::OpenOptionsExt;
    use std::os::unix::io::AsRawFd;
    let speed = baud_constant(baud).ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("unsupported baud rate {baud}"),
        )
    })?;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(libc::O_NOCTTY | libc::O_NONBLOCK)
        .open(path)?;
    let fd = file.as_raw_fd();
    // SAFETY: `fd` is an open descriptor owned by `file`; `tio` is a plain
    // C struct filled by tcgetattr before use.
    unsafe {
        let mut tio: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(fd, &mut tio) != 0 {
            return Err(io::Error::last_os_error());
        }
        libc::cfmakeraw(&mut tio);
        tio.c_cflag |= libc::CLOCAL | libc::CREAD;
        tio.c_cflag &= !(libc::CSTOPB | libc::CRTSCTS | libc::PARENB);
        tio.c_cc[libc::VMIN] = 0;
        tio.c_cc[libc::VTIME] = 0;
        if libc::cfsetispeed(&mut tio, speed) != 0
            || libc::cfsetospeed(&mut tio, speed) != 0
            || libc::tcsetattr(fd, libc::TCSANOW, &tio) != 0
        {
            return Err(io::Error::last_os_error());
        }
        libc::tcflush(fd, libc::TCIOFLUSH);
    }
    Ok(Box::new(FdConn {
        io: file,
        write_timeout: t.io_timeout,
    }))
}

pub(super) fn connect(ep: &Endpoint, t: &LinkTiming) -> io::Result<Box<dyn Conn>> {
    match ep {
        Endpoint::Tcp(a) => connect_tcp(a, t),
        Endpoint::Serial { path, baud } => connect_serial(path, *baud, t),
    }
}

/// Check a baud rate before starting (for the command line).
pub fn check_baud(baud: u32) -> Result<(), String> {
    match baud_constant(baud) {
        Some(_) => Ok(()),
        None => Err(format!(
            "unsupported baud rate {baud}; one of {BAUD_RATES:?}"
        )),
    }
}
