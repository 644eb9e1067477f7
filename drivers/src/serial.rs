//! Serial port discovery (for `--list-ports`).

/// One serial port the system knows about.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PortInfo {
    /// Path to open, e.g. `/dev/ttyACM0`.
    pub path: String,
    /// What kind of port it is, with USB ids where known.
    pub kind: String,
}

/// The serial ports present now (from `/sys/class/tty` on Linux; no libudev needed).
pub fn list_ports() -> Result<Vec<PortInfo>, serialport::Error> {
    let ports = serialport::available_ports()?;
    Ok(ports
        .into_iter()
        .map(|p| PortInfo {
            path: p.port_name,
            kind: match p.port_type {
                serialport::SerialPortType::UsbPort(u) => format!(
                    "usb {:04x}:{:04x}{}{}",
                    u.vid,
                    u.pid,
                    u.manufacturer.map(|m| format!(" {m}")).unwrap_or_default(),
                    u.product.map(|m| format!(" {m}")).unwrap_or_default()
                ),
                serialport::SerialPortType::PciPort => "pci".into(),
                serialport::SerialPortType::BluetoothPort => "bluetooth".into(),
                serialport::SerialPortType::Unknown => "unknown".into(),
            },
        })
        .collect())
}

#[cfg(test)]
mod tests {
    #[test]
    fn listing_does_not_fail() {
        // The VM may have no serial hardware at all; listing must still succeed.
        let ports = super::list_ports();
        assert!(ports.is_ok(), "{ports:?}");
    }
}
