"""heli_hil.jit: the batch kernels' machine-code cache is named by the sources it was
compiled from, so an edit to any of them cannot leave stale code in a batch."""

import numba

from heli_hil import jit


def test_an_edit_anywhere_in_the_sources_names_another_cache(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for root in (a, b):
        (root / "sub").mkdir(parents=True)
        (root / "kernel.py").write_text("def f(x):\n    return x\n")
        (root / "sub" / "plant.py").write_text("def rates(x):\n    return 2.0 * x\n")
    assert jit.sources_hash([a]) == jit.sources_hash([b])
    (b / "sub" / "plant.py").write_text("def rates(x):\n    return 3.0 * x\n")  # not a kernel
    assert jit.sources_hash([a]) != jit.sources_hash([b])


def test_the_kernels_compile_into_the_folder_of_these_sources():
    from heli_hil.device_sim import kernel  # noqa: F401  (its kernels are decorated)

    assert str(jit.cache_dir()) == numba.config.CACHE_DIR
    assert jit.cache_dir().name == jit.sources_hash(jit.roots())
    assert len(jit.roots()) == 3 and all((r / "__init__.py").exists() for r in jit.roots())


def test_a_cache_folder_that_cannot_be_made_leaves_numba_its_own(monkeypatch):
    """A read-only home: no error on import of a kernel, numba's default cache instead."""
    from pathlib import Path

    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    jit._use(Path("/proc/heli_hil/numba/x"))  # /proc takes no folders
    assert numba.config.CACHE_DIR == ""
