"""The teacher node after a refusal, over real Zenoh: a fake learner (driving a fast sim
clock) refuses the human teacher's demonstration on learner/verdict; the person gives one
more, adapted to the reasons, and no more than ``max_extra_demos`` in all."""

from __future__ import annotations

import asyncio

from protocol.messages import Clock, DemoVerdict, Header
from services.runtime import Node
from sim_bridge.teacher_node import TeacherNode, TeacherNodeConfig
from tests.helpers import running, until

TABLE = "gripper 6.0 cm into the table at t=0.40 s (limit +0.0 cm from the table top)"


class FakeLearner(Node):
    """A sim clock ten times faster than the wall and the learner's verdicts."""

    kind = "fake_learner"
    outputs = ("clock", "demo_verdict")

    async def setup(self) -> None:
        self.clock = self.publisher(self.keys.clock)
        self.verdict = self.publisher(self.keys.demo_verdict)

    async def main(self) -> None:
        k = 0
        while True:
            self.clock.put(Clock(header=Header(stamp_ns=k * 100_000_000)))
            k += 1
            await asyncio.sleep(0.01)

    def judge(self, demo_id: str, accepted: bool, reasons: list[str], arm: str = "right") -> None:
        self.verdict.put(DemoVerdict(header=Header(stamp_ns=0), demo_id=demo_id,
                                     skill="assembly", arm=arm, accepted=accepted,
                                     reasons=reasons))


async def test_a_refused_demonstration_is_given_again_adapted_and_bounded(bus) -> None:
    learner = FakeLearner(bus=bus)
    node = TeacherNode(TeacherNodeConfig(model="human", demos=1, noise=False, lead_in_s=0.5,
                                         pause_s=0.5, max_extra_demos=1), bus)
    person = node.teacher
    async with running(learner, node):
        assert await until(lambda: person.truth and node.teacher.next_time
                           > person.truth[0].t_end, timeout=20)
        assert person.finished
        learner.judge("d1", True, [])  # an accepted one asks for nothing
        learner.judge("d1", False, [TABLE], arm="left")  # nor another arm's refusal
        assert await until(lambda: len(node.verdicts) == 1)
        learner.judge("d1", False, [TABLE])
        assert await until(lambda: person.demos == 2)
        assert await until(lambda: len(person.truth) == 2 and person.finished, timeout=20)
        # The second refusal is one too many: the person has given max_extra_demos.
        learner.judge("d2", False, [TABLE])
        assert await until(lambda: len(node.verdicts) == 3)
        await asyncio.sleep(0.3)
    assert node.extra_demos == 1 and person.demos == 2
    (adapted,) = person.adaptations
    assert adapted.cause.startswith("refused:table") and "swivel" in adapted.change
    assert person.truth[1].t_start > person.truth[0].t_end


async def test_without_feedback_the_person_demonstrates_again_unchanged(bus) -> None:
    learner = FakeLearner(bus=bus)
    node = TeacherNode(TeacherNodeConfig(model="human", demos=1, noise=False, lead_in_s=0.5,
                                         pause_s=0.5, feedback=False), bus)
    async with running(learner, node):
        assert await until(lambda: node.teacher.truth, timeout=20)
        learner.judge("d1", False, [TABLE])
        assert await until(lambda: len(node.teacher.truth) == 2, timeout=20)
    assert node.teacher.adaptations == [] and node.extra_demos == 1
