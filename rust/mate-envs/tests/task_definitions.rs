//! A task of a task file keeps its definition (`TaskSpec::definition`: JSON of a task file with
//! that one task), which registers the same task elsewhere (a bundle's `task_definition`):
//! same variants, sizes and description; registering it where the task is known is a no-op,
//! and where another task has its id an error.

use mate_envs::registry::TaskFileFormat;
use mate_envs::Registry;

const FILE: &str = r#"
[[task]]
id = "def-nav"
env = "mpe"
collision_pen = 3

[[task]]
id = "def-lbf"
env = "lbf"
description = "a small foraging task"
size = 7
players = 2
foods = 1
max_steps = 40

[[task]]
id = "def-rware"
env = "rware"
n_agents = 2
size = "tiny"
column_heights = [3, 5]
"#;

fn loaded() -> Registry {
    let mut reg = Registry::builtin();
    reg.load_task_text(FILE, TaskFileFormat::Toml, "my-tasks.toml").unwrap();
    reg
}

#[test]
fn a_definition_registers_the_same_task_in_a_fresh_registry() {
    let reg = loaded();
    for id in ["def-nav", "def-lbf", "def-rware"] {
        let spec = reg.get(id).unwrap();
        let definition = spec.definition.clone().expect("a task file's task has a definition");
        let mut fresh = Registry::builtin();
        assert!(fresh.get(id).is_err());
        assert_eq!(fresh.add_definition(&definition, "a bundle").unwrap(), id);
        let copy = fresh.get(id).unwrap();
        assert_eq!(copy.variants, spec.variants, "{id}");
        assert_eq!(copy.dims, spec.dims, "{id}");
        assert_eq!(copy.description, spec.description, "{id}: a defaulted description names the original file");
        assert_eq!(copy.definition.as_deref(), Some(definition.as_str()), "{id}: the definition of the copy is the same");
    }
    assert!(reg.get("def-nav").unwrap().description.contains("my-tasks.toml"));
}

#[test]
fn built_in_tasks_have_no_definition() {
    assert!(Registry::builtin().tasks().all(|t| t.definition.is_none()));
}

#[test]
fn a_known_task_is_a_no_op_and_another_task_of_that_id_an_error() {
    let mut reg = loaded();
    let definition = reg.get("def-lbf").unwrap().definition.clone().unwrap();
    let before = reg.ids();
    assert_eq!(reg.add_definition(&definition, "a bundle").unwrap(), "def-lbf");
    assert_eq!(reg.ids(), before);

    let other = definition.replace("\"foods\":1", "\"foods\":2");
    assert_ne!(other, definition, "the edit must change the definition: {definition}");
    let err = reg.add_definition(&other, "bundle B").unwrap_err().to_string();
    assert!(err.contains("bundle B") && err.contains("def-lbf") && err.contains("my-tasks.toml"), "{err}");
    // a built-in id with another definition is refused as well
    let builtin = definition.replace("\"def-lbf\"", "\"lbf-8x8-2p-2f\"");
    assert!(reg.add_definition(&builtin, "bundle C").unwrap_err().to_string().contains("lbf-8x8-2p-2f"));
}

#[test]
fn a_definition_must_be_one_valid_task() {
    let mut reg = Registry::builtin();
    let two =
        loaded().get("def-nav").unwrap().definition.clone().unwrap().replace("]}", ",{\"env\":\"mpe\",\"id\":\"x\",\"collision_pen\":1}]}");
    assert!(reg.add_definition(&two, "b").unwrap_err().to_string().contains("exactly one task"), "{two}");
    for bad in ["", "{}", "{\"task\": []}", "[1]", "{\"task\": [{\"env\": \"mpe\", \"id\": \"y\"}]}"] {
        assert!(reg.add_definition(bad, "b").is_err(), "{bad:?}");
    }
    assert_eq!(reg.ids(), Registry::builtin().ids(), "a refused definition registers nothing");
}
