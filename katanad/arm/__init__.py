"""The arm as katanad sees it: model joint angles and the 23-parameter model, over any bus."""
