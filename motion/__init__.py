"""Plane geometry and vehicle motion models shared by the planner and the simulator.

The lowest layer of the project (it imports only numpy): angles (`angles`), polylines
(`polyline`), oriented vehicle boxes (`boxes`), highway-env's kinematic bicycle and nuPlan's
lagged one (`bicycle`), nuPlan's LQR trajectory tracker (`lqr_tracker`), Treiber's Intelligent
Driver Model (`idm`) and nuPlan's comfort bounds (`comfort_bounds`).
"""
