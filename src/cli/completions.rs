//! `detumble completions <shell>`: the completion script of a shell (bash, zsh, fish,
//! elvish, powershell) on stdout, generated from the command line's definition by clap_complete.

use std::process::ExitCode;

use clap::CommandFactory;
use clap_complete::Shell;

use super::Cli;

/// Arguments of `completions`.
#[derive(clap::Args, Debug, Clone)]
pub struct CompletionsArgs {
    /// The shell: bash (`source <(detumble completions bash)`), zsh (a `_detumble` file in
    /// `$fpath`), fish (`detumble completions fish > ~/.config/fish/completions/detumble.fish`).
    pub shell: Shell,
}

/// Print the script.
pub fn run(args: &CompletionsArgs) -> ExitCode {
    clap_complete::generate(args.shell, &mut Cli::command(), "detumble", &mut std::io::stdout());
    ExitCode::SUCCESS
}
