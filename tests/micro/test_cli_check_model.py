"""``fe2 check-model``: a conforming model passes (exit 0), a broken one fails naming the
failure (exit 1), bad parameters are refused (exit 2); numpy only."""

from fe2_dolfinx.cli import main
from fe2_dolfinx.micro.analytic import NeoHookean
from fe2_dolfinx.micro.protocol import ArrayState, Want
from fe2_dolfinx.micro.registry import register_model


class _Stateless(NeoHookean):
    """A model whose state is None: the check must say so."""

    def initial_state(self, n_points):
        return None

    def evaluate(self, kin, state, want=Want()):
        r = super().evaluate(kin, ArrayState(kin.n, {}), want)
        r.state = None
        return r


def test_conforming_models_pass(capsys):
    assert main(["check-model", "neo-hookean", "--set", "mu=2.0", "--set", "lam=1.0"]) == 0
    assert "neo-hookean: conforms" in capsys.readouterr().out
    assert main(["check-model", "affine", "--set", "generate={fibrils=20, seed=2}"]) == 0


def test_broken_model_fails_naming_the_state(capsys):
    register_model("test-stateless", lambda **p: _Stateless(1.0, 1.0), overwrite=True)
    assert main(["check-model", "test-stateless"]) == 1
    out = capsys.readouterr().out
    assert "FAIL initial_state: expected an ArrayState" in out and "NoneType" in out


def test_bad_parameters_refused(capsys):
    assert main(["check-model", "neo-hookean", "--set", "mu"]) == 2
    assert "expected KEY=VALUE" in capsys.readouterr().err
    assert main(["check-model", "neo-hookean", "--set", "mu=true"]) == 2
