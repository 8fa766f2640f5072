"""wtp_msgs/action/Plan is srv/Plan as an action: the same request and answer fields, plus feedback."""

from __future__ import annotations

import pytest


@pytest.mark.ros
def test_the_plan_action_carries_the_plan_services_request_and_answer(ros_ready):
    from wtp_msgs.action import Plan as PlanAction
    from wtp_msgs.srv import Plan as PlanService

    assert PlanAction.Goal.get_fields_and_field_types() == PlanService.Request.get_fields_and_field_types()
    assert PlanAction.Result.get_fields_and_field_types() == PlanService.Response.get_fields_and_field_types()
    assert PlanAction.Feedback.get_fields_and_field_types() == {
        "nodes_expanded": "uint32",
        "elapsed": "builtin_interfaces/Duration",
    }
