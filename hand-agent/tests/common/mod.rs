//! What the hand-agent integration tests share: the shipped config and the left hand with its
//! library.

#![allow(dead_code)] // each test file uses its own part of this

use std::path::{Path, PathBuf};

use tasks::object::Library;
use tasks::HandConfig;

pub fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

pub fn setup() -> (HandConfig, Library) {
    let cfg = HandConfig::load(config_dir().join("hands/left.toml")).unwrap();
    let lib = Library::load(&config_dir(), &cfg.spec).unwrap();
    (cfg, lib)
}
