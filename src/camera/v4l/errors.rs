//! V4L2 failures as device errors, so the capture runner can decide to retry,
//! reopen or give up without knowing the backend.

use std::io;
use std::path::Path;

use nix::errno::Errno;

use crate::error::DeviceErrorKind;
use crate::Error;

/// Classify an error returned by an ioctl, `open` or `poll` on a video node.
///
/// * Gone: `ENODEV` (unplugged while open), `ENOENT`/`ENXIO` (no such node),
///   `ESHUTDOWN` (the USB interface was torn down) -> [`DeviceErrorKind::Disconnected`].
/// * `EBUSY` (another program streams from it), `EACCES`/`EPERM` (no access to
///   the node, or a control is read-only or inactive), `EINVAL`/`ERANGE`/`ENOTTY`
///   (the driver does not support the request) -> [`DeviceErrorKind::Refused`].
/// * `EPROTO`/`EPIPE`/`EILSEQ`/`EOVERFLOW` (garbled or stalled USB transfers)
///   -> [`DeviceErrorKind::Protocol`].
/// * `ETIMEDOUT`/`EAGAIN`/`ETIME` and poll time-outs -> [`DeviceErrorKind::Timeout`].
pub fn kind_of(err: &io::Error) -> DeviceErrorKind {
    if matches!(err.kind(), io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock) {
        return DeviceErrorKind::Timeout;
    }
    let Some(code) = err.raw_os_error() else {
        return DeviceErrorKind::Other;
    };
    match Errno::from_i32(code) {
        Errno::ENODEV | Errno::ENOENT | Errno::ENXIO | Errno::ESHUTDOWN => DeviceErrorKind::Disconnected,
        Errno::EBUSY | Errno::EACCES | Errno::EPERM | Errno::EINVAL | Errno::ERANGE | Errno::ENOTTY => {
            DeviceErrorKind::Refused
        }
        Errno::EPROTO | Errno::EPIPE | Errno::EILSEQ | Errno::EOVERFLOW => DeviceErrorKind::Protocol,
        Errno::ETIMEDOUT | Errno::EAGAIN | Errno::ETIME => DeviceErrorKind::Timeout,
        _ => DeviceErrorKind::Other,
    }
}

/// A device error for `what` failing on the node at `path`, path last.
pub fn device_error(what: &str, path: &Path, err: &io::Error) -> Error {
    let hint = match Errno::from_i32(err.raw_os_error().unwrap_or(0)) {
        Errno::EBUSY => " (is another program using the camera?)",
        Errno::EACCES | Errno::EPERM if what.starts_with("open") => " (is the user in the `video` group?)",
        _ => "",
    };
    Error::device(kind_of(err), format!("{what}: {err}{hint}: {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn os(errno: Errno) -> io::Error {
        io::Error::from_raw_os_error(errno as i32)
    }

    #[test]
    fn errno_classes_map_to_retry_decisions() {
        assert_eq!(kind_of(&os(Errno::ENODEV)), DeviceErrorKind::Disconnected);
        assert_eq!(kind_of(&os(Errno::ENOENT)), DeviceErrorKind::Disconnected);
        assert_eq!(kind_of(&os(Errno::EBUSY)), DeviceErrorKind::Refused);
        assert_eq!(kind_of(&os(Errno::EINVAL)), DeviceErrorKind::Refused);
        assert_eq!(kind_of(&os(Errno::EPROTO)), DeviceErrorKind::Protocol);
        assert_eq!(kind_of(&os(Errno::EAGAIN)), DeviceErrorKind::Timeout);
        assert_eq!(kind_of(&os(Errno::EIO)), DeviceErrorKind::Other);
        // The v4l crate reports a poll time-out as a plain TimedOut error.
        let poll = io::Error::new(io::ErrorKind::TimedOut, "VIDIOC_DQBUF");
        assert_eq!(kind_of(&poll), DeviceErrorKind::Timeout);
        assert_eq!(kind_of(&io::Error::other("x")), DeviceErrorKind::Other);
    }

    #[test]
    fn messages_name_the_step_give_a_hint_and_end_with_the_path() {
        let err = device_error("open", Path::new("/dev/video3"), &os(Errno::EBUSY));
        let msg = err.to_string();
        assert_eq!(err.device_kind(), Some(DeviceErrorKind::Refused));
        assert!(msg.starts_with("device (Refused): open: "), "{msg}");
        assert!(msg.contains("another program"), "{msg}");
        assert!(msg.ends_with("/dev/video3"), "{msg}");
    }
}
