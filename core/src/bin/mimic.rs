//! `mimic`: the headless command-line interface.
fn main() -> anyhow::Result<()> {
    Ok(())
}
