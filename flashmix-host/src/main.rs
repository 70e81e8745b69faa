//! `flashmix`: the command-line front end. It only parses arguments and wires library
//! stages together ([`commands`]); the work lives in the `flashmix_host` library.
// The flags' doc comments are clap's help texts, which name the configuration key a
// flag overrides in brackets (`[train.epochs]`) and placeholders in angle brackets
// (`<out>`): text, not links or HTML.
#![allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]

mod args;
mod commands;
mod progress;

use args::Command;
use clap::Parser;

/// Map-free LiDAR localisation with FlashMix.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

fn main() {
    restore_sigpipe();
    keep_freed_memory();
    let result = match Cli::parse().command {
        Command::Simulate(a) => commands::simulate(a),
        Command::Buffer(a) => commands::buffer(a),
        Command::Train(a) => commands::train(a),
        Command::Export(a) => commands::export(a),
        Command::Eval(a) => commands::eval(a),
        Command::Demo(a) => commands::demo(a),
        Command::Localize(a) => commands::localize(a),
        Command::BoardData(a) => commands::board_data(a),
        Command::Config { preset, list } => commands::config(&preset, list),
        Command::Bench { what } => commands::bench(what),
        Command::Backbone { what } => commands::backbone(what),
        Command::Inspect { file } => commands::inspect(&file),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        // A cause the line before already quotes (`path: reason`, then `reason`) is not
        // repeated.
        let mut last = e.to_string();
        for cause in e.chain().skip(1) {
            let text = cause.to_string();
            if !last.ends_with(&text) {
                eprintln!("  caused by: {text}");
            }
            last = text;
        }
        std::process::exit(1);
    }
}

/// Lets a closed pipe end the process quietly, as it does any other command-line tool's
/// (`flashmix inspect x | head -1`): Rust ignores SIGPIPE, so `println!` into a closed
/// pipe panicked.
#[cfg(unix)]
fn restore_sigpipe() {
    // SAFETY: called first in `main`, before any other thread exists; it sets the
    // disposition of one signal to the system default.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(not(unix))]
fn restore_sigpipe() {}

/// Keeps large freed blocks in the process for reuse. A training step allocates and
/// frees hundreds of megabytes of activations; by default glibc maps each block of more
/// than 32 MB afresh and unmaps it when freed, and every fresh page then costs a fault
/// and zeroing (about a tenth of a step, measured). With these settings the heap keeps
/// what it had at its peak, which the next step needs again.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    const GIB: libc::c_int = 1 << 30;
    // SAFETY: called first in `main`, before any other thread exists or any allocation
    // of this size; `mallopt` only changes two thresholds of glibc's allocator.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, GIB);
        libc::mallopt(libc::M_TRIM_THRESHOLD, GIB);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}
