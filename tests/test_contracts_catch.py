"""The contract suite fails on broken components (it is not a rubber stamp)."""

import time
from typing import Literal

import pytest
import torch
from pydantic import Field

import wamkit
from wamkit.components.codecs.fixed import SpaceToDepth
from wamkit.components.fields import FutureState
from wamkit.components.masks import UncondMask
from wamkit.components.models.action_dit import ActionDiT
from wamkit.components.mtwam.branch import DualStreamBranch
from wamkit.components.mtwam.streams import MotionTarget
from wamkit.components.targets import ActionFlowTarget
from wamkit_testplugin import FutureProprio
from wamkit.components.teachers.classic import LKTracker
from wamkit.core.interfaces import ComponentConfig, LatentCodec, MaskPolicyConfig
from wamkit.core.registry import load_registry
from wamkit.testing import ContractEnv, ContractError, contract_cases, contract_results


class LeakyMask(UncondMask):
    """Lets the cached reference frame read the noisy future video, and blinds actions."""

    name = "leaky"

    class Config(MaskPolicyConfig):
        type: Literal["leaky"] = Field(default="leaky", description="broken on purpose")

    rules = ("ref -> ref, video", "video -> ref, video")


class NoisyLoss(ActionFlowTarget):
    """Loss depends on the clock (not on the seed) and is detached from the prediction."""

    name = "noisy-loss"

    class Config(ActionFlowTarget.Config.__base__):
        type: Literal["noisy-loss"] = Field(default="noisy-loss", description="broken on purpose")

    def loss(self, prediction, batch):
        out = super().loss(prediction.detach(), batch)
        return type(out)(out.loss + (time.perf_counter_ns() % 997 + 1) * 1e-3, out.metrics)


class KeepdimProprio(FutureProprio):
    """Predicts ``[B, 1, P]`` (a keepdim mean), which its loss silently broadcasts against the
    ``[B, P]`` target into ``[B, B, P]``: it trains, on the wrong comparisons."""

    name = "keepdim-proprio"

    class Config(FutureProprio.Config.__base__):
        type: Literal["keepdim-proprio"] = Field(default="keepdim-proprio", description="broken on purpose")
        weight: float = Field(default=0.1, ge=0, description="λ")

    def predict(self, carrier_out):
        return self._head(carrier_out.mean(dim=1, keepdim=True))


class CountingLoss(ActionFlowTarget):
    """Its loss drifts with the number of calls (hidden state), the same on every fresh instance."""

    name = "counting-loss"
    calls = 0

    class Config(ActionFlowTarget.Config.__base__):
        type: Literal["counting-loss"] = Field(default="counting-loss", description="broken on purpose")

    def loss(self, prediction, batch):
        self.calls += 1
        out = super().loss(prediction, batch)
        return type(out)(out.loss * (1 + 1e-3 * self.calls), out.metrics)


class UndeclaredCodec(SpaceToDepth):
    """Honours its spatial factor when built but keeps the base class's declaration."""

    name = "undeclared"

    class Config(SpaceToDepth.Config):
        type: Literal["undeclared"] = Field(default="undeclared", description="broken on purpose")
        spatial_factor: int = Field(default=4, ge=1, description="honoured by the instance only")

    @classmethod
    def declared(cls, config):
        return LatentCodec.declared.__func__(cls, config)  # the class attributes: s = 8


class ShortState(FutureState):
    """Declares a [proprio_dim] field but produces the whole state window, and forgets the flag."""

    name = "short-state"

    class Config(FutureState.Config):
        type: Literal["short-state"] = Field(default="short-state", description="broken on purpose")

    def produce(self, window, normalize):
        return {self.config.field: window[self.config.key].float()}


class OverpromisingMotion(MotionTarget):
    """Declares a batch field its from_teacher() never makes."""

    name = "overpromising-motion"
    produces = ("motion.tracks", "motion.visible", "motion.speed")

    class Config(MotionTarget.Config):
        type: Literal["overpromising-motion"] = Field(default="overpromising-motion", description="broken on purpose")


class ThreeArgumentExpert(ActionDiT):
    """Written to the interface's old ``embed`` signature: no ``context_cache``, which the core
    passes when it samples actions."""

    name = "three-argument"

    class Config(ActionDiT.Config):
        type: Literal["three-argument"] = Field(default="three-argument", description="broken on purpose")

    def embed(self, actions, timesteps, context):
        return super().embed(actions, timesteps, context)


class RaisingBranch(DualStreamBranch):
    """Builds, saves and loads like the dual-stream branch; every method the core calls raises."""

    name = "raising"

    class Config(DualStreamBranch.Config):
        type: Literal["raising"] = Field(default="raising", description="broken on purpose")

    def _raise(self, *args, **kwargs):
        raise RuntimeError("raising branch")

    init_from = enter = attn_qkv = attn_post = predict = _raise


class OverdeclaringTracker(LKTracker):
    """Declares one more query point than it tracks."""

    name = "overdeclaring-tracker"

    class Config(LKTracker.Config):
        type: Literal["overdeclaring-tracker"] = Field(default="overdeclaring-tracker", description="broken on purpose")

    @classmethod
    def declared_outputs(cls, config):
        p, g = config.horizon, config.grid[0] * config.grid[1] + 1
        return {"tracks": (p, g, 2), "visible": (p, g)}

    @property
    def outputs(self):
        return LKTracker.declared_outputs(self.config)


class BrokenPlugin:
    @staticmethod
    @wamkit.hookimpl
    def register_field_producers(register):
        register(ShortState)

    @staticmethod
    @wamkit.hookimpl
    def register_latent_codecs(register):
        register(UndeclaredCodec)

    @staticmethod
    @wamkit.hookimpl
    def register_mask_policies(register):
        register(LeakyMask)

    @staticmethod
    @wamkit.hookimpl
    def register_action_experts(register):
        register(ThreeArgumentExpert)

    @staticmethod
    @wamkit.hookimpl
    def register_branches(register):
        register(RaisingBranch)

    @staticmethod
    @wamkit.hookimpl
    def register_teachers(register):
        register(OverdeclaringTracker)

    @staticmethod
    @wamkit.hookimpl
    def register_targets(register):
        register(NoisyLoss)
        register(OverpromisingMotion)
        register(KeepdimProprio)
        register(CountingLoss)


@pytest.fixture(scope="module")
def broken_registry():
    return load_registry(extra=(BrokenPlugin,))


_ENVS: dict[int, ContractEnv] = {}


def _failures(reg, cls):
    env = _ENVS.setdefault(id(reg), ContractEnv(registry=reg))  # one env: shared in-model runs
    return {name: msg for name, msg in contract_results(cls, reg, env=env).items() if msg != "ok"}


def test_broken_mask_policy_is_caught(broken_registry):
    failed = _failures(broken_registry, LeakyMask)
    assert "query rows that see nothing" in failed["check_mask_boolean_nonempty"]
    assert "inference group 'ref' attends to training-only group 'video'" in failed["check_mask_inference_closed"]
    assert "check_config_roundtrip" not in failed  # the parts that are fine pass


def test_broken_target_is_caught(broken_registry):
    failed = _failures(broken_registry, NoisyLoss)
    assert "differs between two runs" in failed["check_target_loss_deterministic"]
    assert "loss does not require grad" in failed["check_target_gradients"]


def test_a_prediction_that_broadcasts_and_a_loss_with_hidden_state_are_caught(broken_registry):
    failed = _failures(broken_registry, KeepdimProprio)
    assert "loss(): sub((2, 1, 4) and (2, 4)) stretches the prediction to (2, 2, 4); predict() gave (2, 1, 4)" in \
        failed["check_target_no_broadcast"]
    failed = _failures(broken_registry, CountingLoss)
    assert set(failed) == {"check_target_loss_deterministic"}
    assert "differs between two calls with the same inputs" in failed["check_target_loss_deterministic"]


def test_codec_whose_declaration_lies_is_caught(broken_registry):
    failed = _failures(broken_registry, UndeclaredCodec)
    assert "declared(config) gives channels/spatial/temporal (768, 8, 4)" in failed["check_codec_declares_its_geometry"]
    assert "declared CodecGeometry(channels=768, spatial_factor=8" in failed["check_in_model"]  # the encoder refuses it
    assert set(failed) == {"check_codec_declares_its_geometry", "check_in_model"}


def test_expert_written_to_an_old_signature_is_caught(broken_registry):
    failed = _failures(broken_registry, ThreeArgumentExpert)
    assert "embed(self, actions, timesteps, context) cannot take the core's call ActionExpert.embed(" in \
        failed["check_signatures"]
    # and running it where the core runs it fails where training would not: in sampling
    assert "takes 4 positional arguments but 5 were given" in failed["check_in_model"]
    assert set(failed) == {"check_signatures", "check_in_model"}


def test_branch_whose_methods_raise_is_caught(broken_registry):
    failed = _failures(broken_registry, RaisingBranch)
    assert set(failed) == {"check_in_model"}
    assert "in mt-wam with it in place at the tiny size: RuntimeError: raising branch" in failed["check_in_model"]


def test_teacher_whose_declaration_lies_is_caught(broken_registry):
    failed = _failures(broken_registry, OverdeclaringTracker)
    assert set(failed) == {"check_teacher_declares_outputs"}
    assert "gives {'tracks': (2, 65, 2), 'visible': (2, 65)} but the built teacher's outputs are" in \
        failed["check_teacher_declares_outputs"]


def test_field_producer_and_target_fields_that_lie_are_caught(broken_registry):
    failed = _failures(broken_registry, ShortState)
    assert "produce() keys ['proprio.future'] != declared fields ['proprio.future', 'proprio.future_valid']" in \
        failed["check_field_producer_fields"]
    assert "DatasetError: data.fields.contract-short-state (short-state): produced {'proprio.future': (1, 4)}" in \
        failed["check_in_model"]
    failed = _failures(broken_registry, OverpromisingMotion)
    assert "motion.speed" in failed["check_target_produces"]
    # beside the built-in motion target its stream name clashes, and alone it has no teacher: it plans nowhere
    assert "plans in none of its compositions" in failed["check_in_model"]
    assert "adds the token group 'motion', which model.targets.motion adds already" in failed["check_in_model"]


def test_healthy_builtins_pass_every_check(broken_registry):
    for cls in (UncondMask, ActionFlowTarget, FutureState, MotionTarget, ActionDiT, DualStreamBranch, LKTracker):
        assert _failures(broken_registry, cls) == {}


def test_expected_failed_checks_in_a_pytest_run(pytester):
    """What a plugin author writes: failures are reported per (component, check), and
    declared known failures are strict xfails."""
    pytester.makepyfile(test_mine='''
        from wamkit.core.registry import load_registry
        from wamkit.testing import parametrize_with_contracts
        from test_contracts_catch import BrokenPlugin, LeakyMask, NoisyLoss

        REG = load_registry(extra=(BrokenPlugin,))

        @parametrize_with_contracts(components=[LeakyMask], registry=REG)
        def test_mask(component, check):
            check(component)

        @parametrize_with_contracts(components=[NoisyLoss], registry=REG, expected_failed_checks={
            "check_target_loss_deterministic": "known", "check_target_gradients": "known"})
        def test_target(component, check):
            check(component)
    ''')
    pytester.syspathinsert(str(__import__("pathlib").Path(__file__).parent))
    result = pytester.runpytest("-q", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=5 + 10, failed=3, xfailed=2)
    result.stdout.fnmatch_lines(["*test_mask*mask_policy:leaky-check_mask_boolean_nonempty*"])


def test_a_disabled_plugin_is_a_failing_contract_case():
    """A plugin that breaks at load is disabled in the registry; the contract suite over that registry
    reports it instead of silently running no test for it."""

    class BreaksOnLoad:
        @staticmethod
        @wamkit.hookimpl
        def register_targets(register):
            raise RuntimeError("cannot build")

    from wamkit.testing import parametrize_with_contracts

    reg = load_registry(extra=(BreaksOnLoad,), entry_points=False, isolate=True)
    mark = parametrize_with_contracts(registry=reg)
    cases = {p.id: p.values for p in mark.args[1]}
    plugin, check = cases["plugin:BreaksOnLoad-check_plugin_loads"]
    with pytest.raises(ContractError, match="plugin 'BreaksOnLoad' is disabled.*raised in register_targets"):
        check(plugin)


@pytest.mark.parametrize("produced, message", [
    ({"proprio.future": torch.float64}, "field 'proprio.future' is torch.float64, declared torch.float32"),
    ({"proprio.future": torch.int64}, "field 'proprio.future' is torch.int64, declared torch.float32"),
    ({"proprio.future_valid": torch.float32}, "field 'proprio.future_valid' is torch.float32, declared torch.bool"),
])
def test_a_field_producer_of_the_wrong_dtype_is_caught_by_the_contract_and_the_loader(produced, message):
    """Each dtype lie a field producer can tell (float64 / int64 values, a float mask) is caught by the
    contract suite, and by the data loader's check naming ``data.fields.<name>``."""
    from wamkit.runtime.data.windows import DatasetError, check_produced

    class WrongDtype(FutureState):
        """Future state of the wrong dtype."""

        name = "wrong-dtype"

        class Config(FutureState.Config):
            type: Literal["wrong-dtype"] = Field(default="wrong-dtype", description="broken on purpose")

        def produce(self, window, normalize):
            out = super().produce(window, normalize)
            return {k: v.to(produced[k]) if k in produced else v for k, v in out.items()}

    env = ContractEnv(registry=load_registry(entry_points=False))
    for cls, name, check in contract_cases(components=[WrongDtype], env=env):
        if name == "check_field_producer_fields":
            with pytest.raises(ContractError, match=message.replace("(", r"\(").replace(")", r"\)")):
                check(cls)
    p = WrongDtype.build(WrongDtype.Config(), env.ctx)
    out = p.produce(p.example_window(torch.Generator().manual_seed(0)), lambda key, x: x)
    with pytest.raises(DatasetError, match=r"data.fields.future \(wrong-dtype\): produced .* as torch\."):
        check_produced("future", p, out)
