//! `flashmix`: the command-line front end. It only parses arguments and wires library
//! stages together ([`commands`]); the work lives in the `flashmix_host` library.

mod args;
mod commands;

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
