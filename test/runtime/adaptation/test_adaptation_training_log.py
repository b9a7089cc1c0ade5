"""The trainer's log as the manager reads it while the worker writes it."""

from dadt_ros.runtime.adaptation.training_log import read_training_log


def test_training_log_skips_a_torn_row_and_flags_bad_norms(tmp_path):
    log = tmp_path / "trainer" / "log.csv"
    log.parent.mkdir()
    log.write_text(
        "kind,epoch,step,grad_norm\nstep,1,1,2.5\nstep,1,2,nan\nepoch,1,2,9e9\nstep,1,3,"
    )
    found = read_training_log(tmp_path, 1e6)
    assert found.steps == 2 and found.max_grad_norm == 2.5
    assert found.exploded is not None and found.exploded[0] == 2
