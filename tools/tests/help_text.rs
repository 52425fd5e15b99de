//! Every argument of every subcommand of `kestrel`, hidden ones included, says what it is in
//! `--help`: the clap command tree is walked and an argument without help text fails.

/// (command path, argument id) of every argument without help text under `command`.
fn undocumented(command: &clap::Command, path: &str, found: &mut Vec<String>, walked: &mut usize) {
    for arg in command.get_arguments() {
        *walked += 1;
        // clap's own --help and --version carry their text.
        if matches!(arg.get_id().as_str(), "help" | "version") {
            continue;
        }
        let text = arg.get_help().or(arg.get_long_help()).map(|h| h.to_string()).unwrap_or_default();
        if text.trim().is_empty() {
            found.push(format!("{path} {}", arg.get_long().map_or_else(|| arg.get_id().to_string(), |l| format!("--{l}"))));
        }
    }
    for sub in command.get_subcommands() {
        if sub.get_about().is_none_or(|a| a.to_string().trim().is_empty()) && sub.get_name() != "help" {
            found.push(format!("{path} {} (the subcommand has no description)", sub.get_name()));
        }
        undocumented(sub, &format!("{path} {}", sub.get_name()), found, walked);
    }
}

#[test]
fn every_flag_of_every_subcommand_has_help_text() {
    let command = kestrel::cli::command();
    command.clone().debug_assert();
    let (mut found, mut walked) = (Vec::new(), 0);
    undocumented(&command, "kestrel", &mut found, &mut walked);
    eprintln!("{walked} arguments walked");
    assert!(found.is_empty(), "arguments without help text:\n  {}", found.join("\n  "));
    // The walk reaches the subcommands' flags (it is no empty tree), the hidden ones too.
    assert!(walked > 60, "{walked} arguments walked");
    assert!(command.find_subcommand("role").is_some_and(|role| role.get_arguments().any(|a| a.get_id() == "role")));
    let fly = command.find_subcommand("fly").expect("kestrel fly");
    assert!(fly.get_arguments().any(|a| a.get_long() == Some("scenario")));
}
