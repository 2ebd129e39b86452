//! What the tool's browser test and `cargo xtask bench annotate` share to drive a real browser: finding
//! chromium and chromedriver on PATH, chromedriver on a free loopback port (stopped when dropped), and the
//! flags headless chromium needs here. Standard library only; the WebDriver client is the caller's.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Headless chromium with software WebGL (SwiftShader: no GPU here), no sandbox (CI runs as root), and no
/// background connections (a closed network refuses them, many at a time).
pub const CHROMIUM_ARGS: [&str; 11] = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-dev-shm-usage",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--window-size=1400,900",
];

/// The first of `names` found on PATH.
pub fn which(names: &[&str]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    names.iter().find_map(|n| std::env::split_paths(&path).map(|d| d.join(n)).find(|p| p.is_file()))
}

/// Chromium and chromedriver, when both are on PATH.
pub fn find() -> Option<(PathBuf, PathBuf)> {
    Some((which(&["chromium", "chromium-browser", "google-chrome"])?, which(&["chromedriver"])?))
}

/// chromedriver listening on `port` of loopback, killed when dropped.
pub struct Driver {
    child: Child,
    pub port: u16,
}

impl Driver {
    /// Starts `bin` on a free port and waits (20 s at most) until it listens.
    pub fn start(bin: &Path) -> std::io::Result<Driver> {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let child =
            Command::new(bin).arg(format!("--port={port}")).stdout(Stdio::null()).stderr(Stdio::null()).spawn()?;
        let driver = Driver { child, port };
        let t = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            if t.elapsed() > Duration::from_secs(20) {
                return Err(std::io::Error::other(format!(
                    "{} did not listen on port {port} within 20 s",
                    bin.display()
                )));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(driver)
    }

    /// The WebDriver address.
    pub fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
