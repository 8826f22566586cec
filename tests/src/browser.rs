//! A real browser for end-to-end tests: Debian's chromium, headless, driven over the W3C
//! WebDriver protocol by chromedriver (plain HTTP + JSON, through ureq). Screenshots are PNG files.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

pub const CHROMIUM: &str = "/usr/bin/chromium";
pub const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

/// Why browser tests cannot run here, if they cannot.
pub fn unavailable() -> Option<String> {
    for p in [CHROMIUM, CHROMEDRIVER] {
        if !Path::new(p).exists() {
            return Some(format!(
                "{p} is not installed (apt-get install chromium chromium-driver; .ci/run does)"
            ));
        }
    }
    None
}

pub struct Browser {
    driver: Child,
    base: String,
    session: String,
    http: ureq::Agent,
    pub shots: PathBuf,
}

impl Browser {
    /// Starts chromedriver and a headless chromium with a fresh profile under `dir`, which
    /// also receives the screenshots.
    pub fn start(dir: &Path) -> Browser {
        std::fs::create_dir_all(dir).unwrap();
        let port = crate::free_port();
        let mut driver = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver starts");
        let out = driver.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if l.contains("started successfully") {
                    let _ = tx.send(());
                }
            }
        });
        rx.recv_timeout(Duration::from_secs(30))
            .expect("chromedriver says it started");
        let http: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(60)))
            .build()
            .into();
        let base = format!("http://127.0.0.1:{port}");
        let profile = dir.join("profile");
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": CHROMIUM,
                "args": [
                    // WebGL (the 3D panel) on the CPU (SwiftShader), the page composited in
                    // software: through SwiftShader too, compositing halved the frame rate.
                    "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                    "--disable-gpu-compositing",
                    "--disable-background-networking", "--no-first-run",
                    "--disable-dev-shm-usage", "--disable-component-update", "--disable-sync",
                    format!("--user-data-dir={}", profile.display()),
                    "--window-size=1200,1300",
                ]
            }
        }}});
        let v = post(&http, &format!("{base}/session"), &caps);
        let session = v["value"]["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no WebDriver session: {v}"))
            .to_string();
        Browser {
            driver,
            base,
            session,
            http,
            shots: dir.to_path_buf(),
        }
    }

    fn url(&self, path: &str) -> String {
        format!("{}/session/{}{path}", self.base, self.session)
    }

    pub fn goto(&self, url: &str) {
        let v = post(&self.http, &self.url("/url"), &json!({ "url": url }));
        assert!(v["value"].is_null(), "navigating to {url}: {v}");
    }

    /// Runs `script` (a function body; `return` gives the value) in the page.
    pub fn eval(&self, script: &str) -> Value {
        let v = post(
            &self.http,
            &self.url("/execute/sync"),
            &json!({"script": script, "args": []}),
        );
        if v["value"]["error"].is_string() {
            panic!("script failed: {v}\n{script}");
        }
        v["value"].clone()
    }

    /// Polls `script` until it returns true; panics with `what` and the last page text after
    /// `timeout`.
    pub fn wait_until(&self, what: &str, script: &str, timeout: Duration) {
        let t0 = Instant::now();
        loop {
            if self.eval(script) == Value::Bool(true) {
                return;
            }
            if t0.elapsed() > timeout {
                let _ = self.screenshot("timeout.png");
                let text = self.eval("return document.body.innerText");
                panic!("timed out waiting for {what}; the page says:\n{text}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The WebDriver id of the first element matching `css`.
    fn element(&self, css: &str) -> String {
        let v = post(
            &self.http,
            &self.url("/element"),
            &json!({"using": "css selector", "value": css}),
        );
        v["value"]
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .unwrap_or_else(|| panic!("no element {css}: {v}"))
            .to_string()
    }

    /// Clicks the element matching `css` (a real WebDriver click: pointer events).
    pub fn click(&self, css: &str) {
        let id = self.element(css);
        let r = post(
            &self.http,
            &self.url(&format!("/element/{id}/click")),
            &json!({}),
        );
        assert!(r["value"].is_null(), "click on {css}: {r}");
    }

    /// Saves a PNG screenshot of the first element matching `css` as `name`; returns its path.
    pub fn element_screenshot(&self, css: &str, name: &str) -> PathBuf {
        let id = self.element(css);
        let mut r = self
            .http
            .get(&self.url(&format!("/element/{id}/screenshot")))
            .call()
            .expect("element screenshot request");
        let v: Value = r.body_mut().read_json().expect("screenshot JSON");
        let png = decode_base64(v["value"].as_str().expect("base64 PNG"));
        assert!(png.starts_with(b"\x89PNG"), "a PNG");
        let p = self.shots.join(name);
        std::fs::write(&p, png).unwrap();
        p
    }

    /// Saves a PNG screenshot as `name` in the test's folder; returns its path.
    pub fn screenshot(&self, name: &str) -> PathBuf {
        let mut r = self
            .http
            .get(&self.url("/screenshot"))
            .call()
            .expect("screenshot request");
        let v: Value = r.body_mut().read_json().expect("screenshot JSON");
        let png = decode_base64(v["value"].as_str().expect("base64 PNG"));
        assert!(png.starts_with(b"\x89PNG"), "a PNG");
        let p = self.shots.join(name);
        std::fs::write(&p, png).unwrap();
        p
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.http.delete(&self.url("")).call();
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

fn post(http: &ureq::Agent, url: &str, body: &Value) -> Value {
    let mut r = http
        .post(url)
        .send_json(body)
        .unwrap_or_else(|e| panic!("POST {url}: {e}"));
    r.body_mut()
        .read_json()
        .unwrap_or_else(|e| panic!("POST {url}: not JSON: {e}"))
}

/// Standard base64 (the screenshot's encoding).
pub fn decode_base64(s: &str) -> Vec<u8> {
    let val = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0);
    for c in s.bytes().filter_map(val) {
        acc = (acc << 6) | c;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn base64_decodes() {
        assert_eq!(super::decode_base64("aGVsbG8="), b"hello");
        assert_eq!(super::decode_base64("AAEC/w=="), [0, 1, 2, 255]);
    }
}
