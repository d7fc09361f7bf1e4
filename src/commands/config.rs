//! `botlab config init DIR`: write the embedded default config files into a folder.

use std::path::PathBuf;
use std::process::ExitCode;

/// Subcommands of `botlab config`.
#[derive(clap::Subcommand, Clone, Debug)]
pub enum ConfigCommand {
    /// Write the embedded default config files into DIR (to edit and pass as --config DIR).
    Init {
        /// Target folder.
        dir: PathBuf,
        /// Overwrite files that exist there.
        #[arg(long)]
        force: bool,
    },
}

/// `botlab config init DIR`: the embedded defaults written out to edit.
pub fn main(command: &ConfigCommand) -> ExitCode {
    let ConfigCommand::Init { dir, force } = command;
    let (dir, force) = (dir.as_path(), *force);
    match crate::config::ConfigSet::write_defaults(dir, force) {
        Ok(()) => {
            println!("wrote the default config files into {}", dir.display());
            ExitCode::SUCCESS
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            eprintln!("error: config init: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("error: config init {}: {e}", dir.display());
            ExitCode::FAILURE
        }
    }
}
